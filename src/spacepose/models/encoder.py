"""The image encoder: a timm VisionTransformer used as a dense feature extractor, and its weights.

The encoder has no class token and no classification head, like ViTPose's backbone: an image
(B, 3, H, W) becomes one token per p x p patch, (B, H/p * W/p, D), on a (H/p, W/p) grid in row-major
order. Its position embedding is stored at the configured input size and resampled on the fly
(timm's ``dynamic_img_size``) when another size divisible by p comes in.

Weights (``model.encoder.weights``):

- a local file: a timm/torchvision-style state dict (.pth, .pt, .bin, .ckpt), a .safetensors file, a
  big_vision / AugReg ``.npz`` (read by timm's own ``_load_weights``), or an MAE / ViTPose / spacepose
  checkpoint whose backbone keys carry prefixes such as ``module.``, ``backbone.``, ``encoder.``;
- ``hub:<timm model name>``: ``timm.create_model(name, pretrained=True)``, which needs a network
  connection (or timm's cache);
- ``zoo:<name>``: the encoder of an entry of spacepose's own model zoo (``spacepose.zoo``);
- null: timm's random initialisation.

Loading adapts a checkpoint to this encoder and says what it did in a :class:`WeightsReport`
(logged and kept as ``encoder.load_report``):

- The position embedding is resampled (bicubic, timm's ``resample_abs_pos_embed``) from the grid it
  was trained at to this encoder's grid, so 224 x 224 checkpoints load into 256 x 256 or 256 x 192
  models. A class-token slot in it is dropped when the checkpoint has a class token (ImageNet, MAE:
  that slot belonged to the class token) and added to every patch position when it has none
  (ViTPose, whose backbone computes ``x + pos_embed[:, 1:] + pos_embed[:, :1]``), so ViTPose
  backbones reproduce their own patch embeddings exactly.
- ViTPose's ``last_norm`` is this encoder's ``norm``. Its patch embedding's padding of 2 px is not
  reproduced (timm's patch embedding has none); fine-tuning absorbs the 2 px shift.
- A patch-embedding kernel of another patch size is resampled (timm's ``resample_patch_embed``).
- Keys of the same name and another shape are skipped and listed as mismatched.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import torch
from timm.layers import resample_abs_pos_embed, resample_patch_embed
from timm.models.vision_transformer import VisionTransformer, _load_weights
from torch import nn

from spacepose.config import EncoderConfig
from spacepose.weights import HubWeights, WeightsError, ZooWeights, parse_weights

logger = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# Wrappers around a backbone state dict in common checkpoints, outermost first.
_CONTAINER_KEYS = ("state_dict", "model", "module", "encoder")
# Key prefixes that put a ViT inside a larger model (DDP, mmpose, MAE / spacepose, the Encoder here).
_KEY_PREFIXES = ("module.", "backbone.", "encoder.", "vit.")
_RENAMES = {"last_norm.": "norm."}  # ViTPose -> timm


@dataclass
class WeightsReport:
    """What loading a checkpoint into the encoder did.

    matched: model keys loaded; missing: model keys the checkpoint lacks (left at random init);
    unexpected: checkpoint keys the model has no use for; mismatched: (key, checkpoint shape,
    model shape) skipped; notes: adaptations made (resampling, prefix stripping, class-slot handling).
    """

    source: str
    matched: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)
    mismatched: list[tuple[str, tuple[int, ...], tuple[int, ...]]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        def some(names: list[str]) -> str:
            shown = ", ".join(names[:8])
            return shown + (f", ... (+{len(names) - 8})" if len(names) > 8 else "")

        lines = [
            f"encoder weights from {self.source}: {len(self.matched)} matched, {len(self.missing)} missing, "
            f"{len(self.unexpected)} unexpected, {len(self.mismatched)} shape mismatches"
        ]
        if self.missing:
            lines.append(f"  missing (random init): {some(self.missing)}")
        if self.unexpected:
            lines.append(f"  unexpected (ignored): {some(self.unexpected)}")
        for key, got, want in self.mismatched:
            lines.append(f"  shape mismatch (skipped): {key} checkpoint {got} vs model {want}")
        lines += [f"  note: {note}" for note in self.notes]
        return "\n".join(lines)


class ConvStem(nn.Sequential):
    """(B, 3, H, W) -> (B, D, H/p, W/p): log2(p) x (3x3 stride-2 conv, BatchNorm, ReLU), then a 1x1 conv.

    Channels double from D / 2**(n-1) up to D. Replaces the ViT's p x p patch projection; convolutions
    give the small-data inductive bias a from-scratch ViT lacks ("Early convolutions help
    transformers see better", Xiao et al., NeurIPS 2021).
    """

    def __init__(self, embed_dim: int, patch_size: int) -> None:
        steps = int(round(math.log2(patch_size)))
        if 2**steps != patch_size:
            raise ValueError(f"conv_stem needs a power-of-two patch size, got {patch_size}")
        layers: list[nn.Module] = []
        channels = 3
        for i in range(steps):
            out = max(16, embed_dim // 2 ** (steps - 1 - i))
            layers += [nn.Conv2d(channels, out, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(out), nn.ReLU(inplace=True)]
            channels = out
        layers.append(nn.Conv2d(channels, embed_dim, 1))
        super().__init__(*layers)


class ViTEncoder(nn.Module):
    """A timm ViT as a dense feature extractor, with random weights (``build_encoder`` loads them).

    Args:
        input_size: (H, W) the position embedding is stored at; H and W divisible by ``patch_size``.
        patch_size, embed_dim, depth, num_heads, mlp_ratio: the ViT's shape (ViT-B/16: 16, 768, 12,
            12, 4.0).
        drop_path: stochastic depth rate of the last block (timm's linear rule below it).
        conv_stem: 3x3 stride-2 convolutions in place of the patch projection (``ConvStem``).
        pixel_mean, pixel_std: RGB normalisation of [0, 1] pixels, the weights' own.
        frozen: no gradients, and the ViT stays in eval mode (no dropout or drop path) through
            ``model.train()`` (the FE ablation).

    Input: images (B, 3, H, W), uint8 in [0, 255] or float in [0, 1], RGB; H and W divisible by the
    patch size p. Output: (tokens (B, H/p * W/p, D) float, grid (H/p, W/p)).
    """

    def __init__(
        self,
        input_size: tuple[int, int],
        patch_size: int = 16,
        embed_dim: int = 768,
        depth: int = 12,
        num_heads: int = 12,
        mlp_ratio: float = 4.0,
        drop_path: float = 0.0,
        conv_stem: bool = False,
        pixel_mean: tuple[float, float, float] = IMAGENET_MEAN,
        pixel_std: tuple[float, float, float] = IMAGENET_STD,
        frozen: bool = False,
    ) -> None:
        super().__init__()
        height, width = input_size
        if height % patch_size or width % patch_size:
            raise ValueError(f"input size {input_size} must be divisible by the patch size {patch_size}")
        self.patch_size = patch_size
        self.embed_dim = embed_dim
        self.frozen = frozen
        self.vit = VisionTransformer(
            img_size=(height, width),
            patch_size=patch_size,
            embed_dim=embed_dim,
            depth=depth,
            num_heads=num_heads,
            mlp_ratio=mlp_ratio,
            drop_path_rate=drop_path,
            num_classes=0,
            global_pool="",
            class_token=False,
            dynamic_img_size=True,
        )
        if conv_stem:
            # timm's PatchEmbed only calls self.proj(x) and expects (B, D, H/p, W/p) back.
            self.vit.patch_embed.proj = ConvStem(embed_dim, patch_size)
        # Constants of the config, not learnt state (checkpoints record them in their config).
        self.register_buffer("pixel_mean", torch.tensor(pixel_mean, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(pixel_std, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.load_report: WeightsReport | None = None  # set by build_encoder when it loads weights
        if self.frozen:
            self.requires_grad_(False)
            self.vit.eval()

    @property
    def grid_size(self) -> tuple[int, int]:
        """The token grid (H/p, W/p) of the configured input size (the stored position embedding)."""
        grid = self.vit.patch_embed.grid_size
        return int(grid[0]), int(grid[1])

    def train(self, mode: bool = True) -> ViTEncoder:
        super().train(mode)
        if self.frozen:
            self.vit.eval()  # FE: a frozen encoder must not drop paths or update statistics
        return self

    def position_embedding(self, grid: tuple[int, int]) -> torch.Tensor:
        """The position embedding resampled to ``grid``: (1, grid[0] * grid[1], D)."""
        return resample_abs_pos_embed(
            self.vit.pos_embed, new_size=list(grid), old_size=list(self.grid_size), num_prefix_tokens=0
        )

    def normalize(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 [0, 255] or float [0, 1] (B, 3, H, W) -> normalised float (B, 3, H, W)."""
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
        return (x - self.pixel_mean) / self.pixel_std

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int]]:
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"encoder expects images (B, 3, H, W), got {tuple(images.shape)}")
        height, width = images.shape[-2:]
        if height % self.patch_size or width % self.patch_size:
            raise ValueError(
                f"encoder input {height}x{width} must be divisible by the patch size {self.patch_size}"
            )
        tokens = self.vit.forward_features(self.normalize(images))
        return tokens, (height // self.patch_size, width // self.patch_size)


def build_encoder(cfg: EncoderConfig, input_size: tuple[int, int], load_weights: bool = True) -> ViTEncoder:
    """The encoder ``cfg`` describes at ``input_size`` (H, W), with ``cfg.weights`` loaded unless
    ``load_weights`` is False (random init, for a model whose state dict comes from a checkpoint).

    Normalisation: ``cfg.pixel_mean`` / ``cfg.pixel_std``, ImageNet's when unset (a run resolves them
    from the weights first, ``resolve_normalization``).
    """
    encoder = ViTEncoder(
        tuple(input_size),
        patch_size=cfg.patch_size,
        embed_dim=cfg.embed_dim,
        depth=cfg.depth,
        num_heads=cfg.num_heads,
        mlp_ratio=cfg.mlp_ratio,
        drop_path=cfg.drop_path,
        conv_stem=cfg.conv_stem,
        pixel_mean=tuple(cfg.pixel_mean) if cfg.pixel_mean is not None else IMAGENET_MEAN,
        pixel_std=tuple(cfg.pixel_std) if cfg.pixel_std is not None else IMAGENET_STD,
        frozen=cfg.frozen,
    )
    if load_weights and cfg.weights is not None:
        encoder.load_report = load_encoder_weights(encoder, cfg.weights)
    return encoder


# ----------------------------------------------------------------------------------------------
# Weight loading


def resolve_normalization(cfg: EncoderConfig) -> EncoderConfig:
    """``cfg`` with ``pixel_mean`` / ``pixel_std`` filled from its weights when unset.

    hub:NAME: timm's pretrained configuration of NAME (read offline, no download); zoo:NAME: the
    entry's recorded encoder normalisation; anything else: ImageNet's mean and std.
    """
    import dataclasses

    if cfg.pixel_mean is not None and cfg.pixel_std is not None:
        return cfg
    mean, std = IMAGENET_MEAN, IMAGENET_STD
    source = parse_weights(cfg.weights) if cfg.weights else None
    if isinstance(source, HubWeights) and source.name is not None:
        import timm

        pretrained = timm.models.get_pretrained_cfg(source.name)
        if pretrained is not None and pretrained.mean is not None and pretrained.std is not None:
            mean, std = tuple(pretrained.mean), tuple(pretrained.std)
    elif isinstance(source, ZooWeights):
        from spacepose.weights import zoo

        recorded = zoo.read_zoo_model(source.name)["config"]["model"]["encoder"]
        if recorded.get("pixel_mean") is not None and recorded.get("pixel_std") is not None:
            mean, std = tuple(recorded["pixel_mean"]), tuple(recorded["pixel_std"])
    return dataclasses.replace(cfg, pixel_mean=tuple(float(v) for v in mean), pixel_std=tuple(float(v) for v in std))


def load_encoder_weights(encoder: ViTEncoder, weights: str) -> WeightsReport:
    """Load ``weights`` (a file or ``hub:<timm name>``) into ``encoder``; log and return the report.

    Raises WeightsError naming the file when it cannot be read, holds no state dict or shares no
    parameter with the encoder, and when a hub model cannot be fetched (offline).
    """
    source = parse_weights(weights)
    if isinstance(source, HubWeights):
        if source.name is None:
            raise WeightsError("model.encoder.weights = hub: name the timm model, e.g. hub:vit_base_patch16_224.augreg_in21k")
        state_dict = _hub_state_dict(source.name)
        report = WeightsReport(source=str(source))
    elif isinstance(source, ZooWeights):
        from spacepose.weights import zoo

        state_dict = zoo.read_zoo_model(source.name)["model"]  # the whole model; the encoder.* keys fit
        report = WeightsReport(source=str(source))
    else:
        path = source.path
        if not path.is_file():
            raise WeightsError(f"model.encoder.weights: file {path} does not exist")
        report = WeightsReport(source=str(path))
        if path.suffix == ".npz":
            state_dict = _npz_state_dict(path, encoder)
            report.notes.append("read by timm's big_vision .npz loader")
        else:
            state_dict = _read_state_dict(path)
    _load_into(encoder.vit, state_dict, report)
    # A partial load is a warning (Python prints warnings even with no logging configured): a
    # silently random part of the encoder would look like a poor recipe, not like a wrong file.
    logger.log(logging.WARNING if report.missing or report.mismatched else logging.INFO, "%s", report)
    return report


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """A flat {name: tensor} dict from a .safetensors or torch checkpoint file, unwrapped."""
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        try:
            return load_file(str(path), device="cpu")
        except Exception as exc:  # safetensors raises its own error types
            raise WeightsError(f"{path}: not a readable safetensors file ({exc})") from None
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors come in many types
        raise WeightsError(
            f"{path}: not a readable torch checkpoint (loaded with weights_only=True): {exc}"
        ) from None
    return _unwrap(obj, path)


def _unwrap(obj: object, path: Path) -> dict[str, torch.Tensor]:
    """Descend through {"state_dict" | "model" | "module": ...} wrappers to the tensors."""
    while isinstance(obj, dict):
        tensors = {k: v for k, v in obj.items() if isinstance(k, str) and isinstance(v, torch.Tensor)}
        if tensors:
            return tensors
        inner = next((obj[k] for k in _CONTAINER_KEYS if isinstance(obj.get(k), dict)), None)
        if inner is None:
            break
        obj = inner
    raise WeightsError(
        f"{path}: expected a state dict (a mapping of parameter names to tensors, possibly under "
        f"'state_dict' or 'model'), got {type(obj).__name__}"
    )


def _hub_state_dict(name: str) -> dict[str, torch.Tensor]:
    """The pretrained state dict of a timm model from the hub."""
    import timm

    try:
        model = timm.create_model(name, pretrained=True)
    except Exception as exc:  # network, hub and unknown-name errors all end here
        raise WeightsError(
            f"model.encoder.weights = 'hub:{name}': could not get the pretrained timm model ({exc}). "
            "Offline, download the checkpoint elsewhere (e.g. the model's .safetensors from the "
            "Hugging Face hub page timm/" + name + ") and set model.encoder.weights to its path."
        ) from None
    return model.state_dict()


def _npz_state_dict(path: Path, encoder: ViTEncoder) -> dict[str, torch.Tensor]:
    """Read a big_vision .npz with timm's loader into a twin ViT that has a class token."""
    vit = encoder.vit
    errors = []
    for class_token in (True, False):  # AugReg checkpoints have one; some big_vision ones do not
        twin = VisionTransformer(
            img_size=vit.patch_embed.img_size,
            patch_size=vit.patch_embed.patch_size,
            embed_dim=vit.embed_dim,
            depth=len(vit.blocks),
            num_heads=vit.blocks[0].attn.num_heads,
            mlp_ratio=vit.blocks[0].mlp.fc1.out_features / vit.embed_dim,
            num_classes=0,
            global_pool="token" if class_token else "",
            class_token=class_token,
            weight_init="skip",
        )
        try:
            with torch.no_grad():
                _load_weights(twin, str(path))
        except Exception as exc:  # KeyError for absent arrays, RuntimeError for shapes, OSError...
            errors.append(f"{type(exc).__name__}: {exc}")
            continue
        return twin.state_dict()
    raise WeightsError(
        f"{path}: not a big_vision ViT .npz matching this encoder (embed_dim {vit.embed_dim}, depth "
        f"{len(vit.blocks)}): {'; '.join(errors)}"
    )


def _strip_prefixes(state_dict: dict[str, torch.Tensor], report: WeightsReport) -> dict[str, torch.Tensor]:
    """Keep the keys under known wrapper prefixes (``backbone.`` ...), prefixes removed."""
    changed = True
    while changed:
        changed = False
        for prefix in _KEY_PREFIXES:
            inside = {k[len(prefix) :]: v for k, v in state_dict.items() if k.startswith(prefix)}
            if inside:
                report.unexpected += [k for k in state_dict if not k.startswith(prefix)]
                report.notes.append(f"took the keys under '{prefix}'")
                state_dict, changed = inside, True
    renamed = {}
    for key, value in state_dict.items():
        for old, new in _RENAMES.items():
            if key.startswith(old):
                key = new + key[len(old) :]
        renamed[key] = value
    return renamed


def _checkpoint_grid(num_tokens: int, model_grid: tuple[int, int]) -> tuple[int, int]:
    """The (rows, cols) grid that ``num_tokens`` position tokens were trained on.

    The model's own grid when the count matches; a square when the count is a square; otherwise
    the factorisation closest to the model's aspect ratio (e.g. ViTPose's 16 x 12 for 192).
    """
    if num_tokens == model_grid[0] * model_grid[1]:
        return model_grid
    side = math.isqrt(num_tokens)
    if side * side == num_tokens:
        return side, side
    aspect = math.log(model_grid[0] / model_grid[1])
    pairs = [(r, num_tokens // r) for r in range(1, num_tokens + 1) if num_tokens % r == 0]
    return min(pairs, key=lambda rc: abs(math.log(rc[0] / rc[1]) - aspect))


def _adapt_pos_embed(
    pos_embed: torch.Tensor, has_class_token: bool, vit: VisionTransformer, report: WeightsReport
) -> torch.Tensor:
    """A checkpoint's (1, L, D) position embedding -> (1, N, D) on the model's grid, no prefix slot.

    Without a class token in the checkpoint, a leading slot is recognised when L is no plausible
    grid but L - 1 is (ViTPose: 193 = 1 + 16 x 12).
    """
    grid = (int(vit.patch_embed.grid_size[0]), int(vit.patch_embed.grid_size[1]))
    num_tokens = pos_embed.shape[1]
    if has_class_token:
        report.notes.append("dropped the class-token slot of pos_embed (the checkpoint has a class token)")
        pos_embed = pos_embed[:, 1:]
    elif not _plausible_grid(num_tokens, grid) and _plausible_grid(num_tokens - 1, grid):
        report.notes.append("added the leading slot of pos_embed to every patch position (ViTPose)")
        pos_embed = pos_embed[:, 1:] + pos_embed[:, :1]
    old_grid = _checkpoint_grid(pos_embed.shape[1], grid)
    if old_grid != grid:
        pos_embed = resample_abs_pos_embed(pos_embed, new_size=list(grid), old_size=list(old_grid), num_prefix_tokens=0)
        report.notes.append(f"resampled pos_embed from a {old_grid[0]}x{old_grid[1]} to a {grid[0]}x{grid[1]} grid")
    return pos_embed


def _plausible_grid(num_tokens: int, grid: tuple[int, int]) -> bool:
    """Whether ``num_tokens`` is the model's token count or rows x cols with an aspect in [1/2, 2]."""
    if num_tokens == grid[0] * grid[1]:
        return True
    for rows in range(1, math.isqrt(max(num_tokens, 0)) + 1):
        cols = num_tokens // rows
        if rows * cols == num_tokens and cols <= 2 * rows:
            return True
    return False


def _load_into(vit: VisionTransformer, state_dict: dict[str, torch.Tensor], report: WeightsReport) -> None:
    """Adapt ``state_dict`` to ``vit``, load what fits, fill ``report``; ValueError if nothing fits."""
    state_dict = _strip_prefixes(dict(state_dict), report)
    has_class_token = "cls_token" in state_dict
    if "pos_embed" in state_dict and state_dict["pos_embed"].dim() == 3:
        state_dict["pos_embed"] = _adapt_pos_embed(state_dict["pos_embed"], has_class_token, vit, report)
    kernel = state_dict.get("patch_embed.proj.weight")
    # A conv stem (EncoderConfig.conv_stem) has no single patch kernel to resample.
    model_kernel = vit.patch_embed.proj.weight if isinstance(vit.patch_embed.proj, nn.Conv2d) else None
    if kernel is not None and model_kernel is not None and kernel.dim() == 4 and kernel.shape[:2] == model_kernel.shape[:2]:
        if kernel.shape[-2:] != model_kernel.shape[-2:]:
            state_dict["patch_embed.proj.weight"] = resample_patch_embed(kernel, list(model_kernel.shape[-2:]))
            report.notes.append(
                f"resampled the patch embedding from {tuple(kernel.shape[-2:])} to {tuple(model_kernel.shape[-2:])}"
            )
    model_state = vit.state_dict()
    loadable = {}
    for key, value in state_dict.items():
        if key not in model_state:
            report.unexpected.append(key)
        elif value.shape != model_state[key].shape:
            report.mismatched.append((key, tuple(value.shape), tuple(model_state[key].shape)))
        else:
            loadable[key] = value.to(model_state[key].dtype)
    report.matched = sorted(loadable)
    mismatched = {key for key, _, _ in report.mismatched}
    report.missing = sorted(k for k in model_state if k not in loadable and k not in mismatched)
    if not loadable:
        raise WeightsError(
            f"{report.source}: no parameter matches the ViT encoder (embed_dim {vit.embed_dim}, depth "
            f"{len(vit.blocks)}); checkpoint keys start {sorted(state_dict)[:5]}"
        )
    vit.load_state_dict(loadable, strict=False)

