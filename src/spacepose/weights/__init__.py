"""Where weights come from, parsed in one place: spacepose's zoo, a hub, or a local file.

A weights reference is the text a user writes in a config key or a flag:

- ``zoo:NAME``: an entry of spacepose's own model zoo (``spacepose.weights.zoo``), checksum verified;
- ``hub:NAME``: a model of a hub, read from its local cache or downloaded (timm's model names for
  the encoder); ``hub`` alone: the component's default (torchvision's RAFT weights for the flow);
- anything else: a local file (``~`` expanded).

``parse_weights`` turns that text into one of three typed objects, so that the code that loads an
encoder, a flow model or a whole checkpoint branches on a type, never on a string prefix. The
checkpoint file format lives in ``spacepose.weights.checkpoint``; model building from a checkpoint
in ``spacepose.models.loading`` (a layer above: it needs the models).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Union

ZOO_PREFIX = "zoo:"
HUB_PREFIX = "hub:"


class WeightsError(ValueError):
    """Weights that cannot be had or do not fit: a missing or unreadable file, a hub that cannot be
    reached (offline), a state dict that shares nothing with the model. The message names the
    config key or file and says what to do."""


@dataclass(frozen=True)
class ZooWeights:
    """An entry of spacepose's zoo, by its bare name (``cpu-single-frame``)."""

    name: str

    def __str__(self) -> str:
        return f"{ZOO_PREFIX}{self.name}"


@dataclass(frozen=True)
class HubWeights:
    """A hub model by name (timm's ``vit_base_patch16_224.augreg_in21k``), or None: the default
    weights of the component that loads it (torchvision's RAFT)."""

    name: str | None = None

    def __str__(self) -> str:
        return "hub" if self.name is None else f"{HUB_PREFIX}{self.name}"


@dataclass(frozen=True)
class FileWeights:
    """A local file: a state dict, a spacepose checkpoint or run folder, a .safetensors or .npz."""

    path: Path

    def __str__(self) -> str:
        return str(self.path)


Weights = Union[ZooWeights, HubWeights, FileWeights]


def parse_weights(text: str | Path) -> Weights:
    """``zoo:NAME`` -> ZooWeights, ``hub:NAME`` / ``hub`` -> HubWeights, else FileWeights.

    WeightsError for ``zoo:`` or ``hub:`` with no name (a truncated reference, not a file)."""
    if isinstance(text, Path):
        return FileWeights(text.expanduser())
    if text == "hub":
        return HubWeights(None)
    for prefix, kind in ((ZOO_PREFIX, ZooWeights), (HUB_PREFIX, HubWeights)):
        if text.startswith(prefix):
            name = text[len(prefix):]
            if not name:
                raise WeightsError(f"{text!r}: a {prefix} reference needs a name after the colon")
            return kind(name)
    return FileWeights(Path(text).expanduser())


def is_zoo_reference(text: str | Path | None) -> bool:
    """Whether ``text`` names a zoo entry (``zoo:NAME``)."""
    return text is not None and not isinstance(text, Path) and str(text).startswith(ZOO_PREFIX)


__all__ = ["FileWeights", "HubWeights", "Weights", "WeightsError", "ZooWeights", "is_zoo_reference", "parse_weights"]
