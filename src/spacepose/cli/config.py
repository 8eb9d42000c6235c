"""``spacepose config NAME [key=value ...]``: the resolved configuration as YAML, every value sourced.

Like mmpose's ``print_config`` or detectron2's habit of printing the full config: a preset sets a
few keys over spacepose's defaults, its ``base`` sets others, and overrides set more; this shows
the result, each value followed by where it came from: ``paper.yaml`` (with the note written
beside it there, e.g. "ViTPose: ..." for a value the paper does not state), ``override`` or
``default`` (spacepose.config). The output loads back as a config file.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import yaml

from spacepose.config import (
    _layers,
    _resolve_source,
    config_to_dict,
    load_config,
    parse_override,
)


def _leaves(data: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys of the non-mapping values of a nested dict."""
    keys = []
    for key, value in data.items():
        if isinstance(value, dict):
            keys += _leaves(value, f"{prefix}{key}.")
        else:
            keys.append(f"{prefix}{key}")
    return keys


def inline_notes(path: Path) -> dict[str, str]:
    """{dotted key: the comment written on its line} of a preset file (keys of a flow mapping
    ``{a: 1, b: 2}  # note`` share its line's note; a mapping key's note covers its children)."""
    notes: dict[str, str] = {}
    stack: list[tuple[int, str]] = []  # (indent, key) of the enclosing block mappings
    for raw in path.read_text().splitlines():
        code, _, comment = raw.partition(" #")
        if not code.strip() or code.lstrip().startswith("#"):
            continue
        indent = len(code) - len(code.lstrip())
        key, colon, rest = code.strip().partition(":")
        if not colon:
            continue
        while stack and stack[-1][0] >= indent:
            stack.pop()
        dotted = ".".join([k for _, k in stack] + [key.strip()])
        rest = rest.strip()
        note = comment.strip()
        if rest.startswith("{") and note:
            inner = yaml.safe_load(rest)
            for leaf in _leaves(inner if isinstance(inner, dict) else {}, f"{dotted}."):
                notes[leaf] = note
        if note:
            notes[dotted] = note
        if not rest:
            stack.append((indent, key.strip()))
    return notes


def value_sources(preset: str, overrides: list[str]) -> dict[str, str]:
    """{dotted key: where its value was last set}, for the keys a preset file or override sets."""
    sources: dict[str, str] = {}
    for path, data in _layers(_resolve_source(preset)):
        notes = inline_notes(path)
        for key in _leaves(data):
            parts = key.split(".")
            note = next((notes[".".join(parts[:n])] for n in range(len(parts), 0, -1) if ".".join(parts[:n]) in notes), "")
            sources[key] = f"{path.name}: {note}" if note else path.name
    for text in overrides:
        key, _ = parse_override(text)
        sources[key] = "override"
    return sources


def describe_config(preset: str, overrides: list[str] | None = None) -> str:
    """The resolved config of ``preset`` with ``overrides`` as commented YAML."""
    overrides = list(overrides or [])
    cfg = load_config(preset, overrides)
    sources = value_sources(preset, overrides)
    lines = [f"# spacepose config {preset}{''.join(' ' + o for o in overrides)}: the resolved configuration.",
             "# Each value says where it was set: a preset file (with its note), an override, or the default."]

    def emit(data: dict[str, Any], prefix: str, indent: int) -> None:
        for key, value in data.items():
            dotted = f"{prefix}{key}"
            if isinstance(value, dict):
                lines.append(f"{' ' * indent}{key}:")
                emit(value, f"{dotted}.", indent + 2)
            else:
                lines.append(f"{' ' * indent}{key}: {json.dumps(value)}  # {sources.get(dotted, 'default')}")

    emit(config_to_dict(cfg), "", 0)
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("preset", help="preset name (cpu, paper, paper-plus, n-ma, fe) or a YAML file")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. train.epochs=5")


def run(args: argparse.Namespace) -> int:
    print(describe_config(args.preset, args.overrides), end="")
    return 0
