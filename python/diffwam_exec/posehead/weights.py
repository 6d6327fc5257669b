"""The pose head's weights in and out, block by block, as safetensors files.

A *block* is one of the head's top-level modules (``config.BLOCKS``: ``front_end``,
``state_fusion``, ``factorized``, ...). The paper freezes ``front_end`` (per-tap norm and
projection, fusion logits) and ``factorized`` (the four spatio-temporal blocks) because they come
from the prepared video-feature interface (sec:predictive_features); ``load_blocks`` is how they
get there, instead of staying at their seeded initial values.

Two naming conventions (``names``):

* ``"module"``: our own module names, exactly the state-dict keys (``front_end.norms.0.weight``,
  ``factorized.blocks.2.ffn.net.0.bias``, ...). ``save_blocks`` writes these.
* ``"provider"``: the feature provider's export (docs/POSEHEAD.md, "Loading prepared blocks"),
  keyed by DiT block number rather than by our tap position, so that a file does not depend on
  the order the taps are configured in:

  ========================================  ===============================================
  provider tensor                            module tensor
  ========================================  ===============================================
  ``taps.{l}.norm.weight`` / ``.bias``       ``front_end.norms.{i}.weight`` / ``.bias``
  ``taps.{l}.proj.weight`` / ``.bias``       ``front_end.projections.{i}.weight`` / ``.bias``
  ``taps.{l}.fusion_logit`` (a scalar)       ``front_end.fusion_logits[i]``
  ``spatiotemporal.{rest}``                  ``factorized.{rest}``
  ========================================  ===============================================

  where ``l`` is the DiT block and ``i`` its index in ``PoseHeadConfig.dit_blocks``. Other blocks
  have no provider names.

Loading checks everything before it changes anything: a tensor that no model tensor has the name
of (unexpected), one of the requested blocks' tensors that the file lacks (missing) and a shape
that differs (mis-shaped) are each named in a ``WeightsError``, and the model is left as it was.
A file that covers only part of a block is refused unless ``allow_partial=True``; then the
missing tensors keep their current values and are listed in the result.
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.config import BLOCKS, PoseHeadConfig

FORMAT_NAME = "diffwam-posehead-blocks"
FORMAT_VERSION = "1"
NAMINGS = ("module", "provider")
PROVIDER_BLOCKS = ("front_end", "factorized")


class WeightsError(InvalidArgumentError):
    """A weights file that does not fit the model (or is not one): nothing was loaded."""


@dataclass(frozen=True)
class BlockLoad:
    """What ``load_blocks`` did: the file and its sha256, the blocks loaded (in ``BLOCKS``
    order), the tensors copied and, with ``allow_partial``, those left at their values."""

    path: str
    sha256: str
    blocks: tuple[str, ...]
    tensors: int
    left_unchanged: tuple[str, ...] = ()

    def as_json(self) -> dict:
        return {"path": self.path, "sha256": self.sha256, "blocks": list(self.blocks), "tensors": self.tensors,
                "left_unchanged": list(self.left_unchanged)}


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for chunk in iter(lambda: file.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def unwrap(model: nn.Module) -> nn.Module:
    """The module inside a DistributedDataParallel wrapper (or the module itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def block_of(name: str) -> str:
    """The block a state-dict key belongs to (its first component)."""
    return name.split(".", 1)[0]


def _blocks_argument(blocks: Iterable[str] | None, default: Iterable[str]) -> tuple[str, ...]:
    chosen = tuple(default if blocks is None else blocks)
    unknown = [b for b in chosen if b not in BLOCKS]
    if unknown:
        raise InvalidArgumentError(f"unknown blocks {unknown}: the pose head's blocks are {list(BLOCKS)}")
    if not chosen:
        raise InvalidArgumentError("no blocks named")
    return tuple(b for b in BLOCKS if b in chosen)


def _naming(names: str) -> str:
    if names not in NAMINGS:
        raise InvalidArgumentError(f"names must be one of {NAMINGS}, got {names!r}")
    return names


def _head(model: nn.Module) -> nn.Module:

    inner = unwrap(model)
    if not all(hasattr(inner, block) for block in BLOCKS):
        raise InvalidArgumentError(f"{type(inner).__name__} is not a pose head (it lacks the blocks {list(BLOCKS)})")
    return inner


def to_provider_names(tensors: Mapping[str, torch.Tensor], config: PoseHeadConfig) -> dict[str, torch.Tensor]:
    """Module-named tensors of ``front_end`` and ``factorized`` under the provider's names."""
    out: dict[str, torch.Tensor] = {}
    pattern = re.compile(r"front_end\.(norms|projections)\.(\d+)\.(weight|bias)$")
    for name, tensor in tensors.items():
        if name == "front_end.fusion_logits":
            for i, dit_block in enumerate(config.dit_blocks):
                out[f"taps.{dit_block}.fusion_logit"] = tensor[i].clone()
        elif match := pattern.match(name):
            kind = "norm" if match[1] == "norms" else "proj"
            out[f"taps.{config.dit_blocks[int(match[2])]}.{kind}.{match[3]}"] = tensor
        elif name.startswith("factorized."):
            out["spatiotemporal." + name[len("factorized."):]] = tensor
        else:
            raise WeightsError(f"{name}: block {block_of(name)!r} has no provider name (only {PROVIDER_BLOCKS} do)")
    return out


def from_provider_names(tensors: Mapping[str, torch.Tensor], config: PoseHeadConfig) -> dict[str, torch.Tensor]:
    """The provider's tensors under our module names (the table in the module doc). A name that
    fits no rule, or a tap of a DiT block the configuration does not read, is unexpected."""
    out: dict[str, torch.Tensor] = {}
    unexpected: list[str] = []
    logits: dict[int, torch.Tensor] = {}
    pattern = re.compile(r"taps\.(\d+)\.(norm|proj|fusion_logit)(?:\.(weight|bias))?$")
    for name, tensor in tensors.items():
        match = pattern.match(name)
        if match and int(match[1]) in config.dit_blocks and (match[2] == "fusion_logit") == (match[3] is None):
            tap = config.dit_blocks.index(int(match[1]))
            if match[2] == "fusion_logit":
                if tensor.numel() != 1:
                    raise WeightsError(f"{name}: shape {tuple(tensor.shape)}, expected a scalar")
                logits[tap] = tensor.reshape(())
            else:
                module = "norms" if match[2] == "norm" else "projections"
                out[f"front_end.{module}.{tap}.{match[3]}"] = tensor
        elif name.startswith("spatiotemporal."):
            out["factorized." + name[len("spatiotemporal."):]] = tensor
        else:
            unexpected.append(name)
    if unexpected:
        raise WeightsError(f"unexpected tensors (no module of this head, DiT blocks read: "
                           f"{list(config.dit_blocks)}): {sorted(unexpected)}")
    if logits:
        if len(logits) != config.n_taps:
            absent = [f"taps.{config.dit_blocks[i]}.fusion_logit" for i in range(config.n_taps) if i not in logits]
            raise WeightsError(f"missing tensors: {absent} (the fusion logits come together)")
        out["front_end.fusion_logits"] = torch.stack([logits[i] for i in range(config.n_taps)])
    return out


def save_blocks(model: nn.Module, path: str | os.PathLike, blocks: Iterable[str] | None = None,
                names: str = "module") -> Path:
    """Write ``blocks`` (default: all) of ``model`` to a safetensors file, atomically (a
    temporary file, then a rename). ``names="provider"``: the provider's names (front_end and
    factorized only)."""
    from safetensors.torch import save_file

    head = _head(model)
    chosen = _blocks_argument(blocks, BLOCKS)
    names = _naming(names)
    state = {name: tensor.detach().to("cpu").contiguous().clone()
             for name, tensor in head.state_dict().items() if block_of(name) in chosen}
    if names == "provider":
        state = to_provider_names(state, head.config)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".tmp")
    save_file(state, str(temporary), metadata={"format": FORMAT_NAME, "version": FORMAT_VERSION,
                                               "names": names, "blocks": ",".join(chosen)})
    os.replace(temporary, path)
    return path


def read_blocks(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """(tensors, metadata) of a safetensors file; a WeightsError if it is not one."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file")
    try:
        with safe_open(str(path), framework="pt", device="cpu") as file:
            metadata = dict(file.metadata() or {})
            tensors = {name: file.get_tensor(name) for name in file.keys()}
    except Exception as error:  # safetensors raises its own error types for a damaged header
        raise WeightsError(f"{path}: not a readable safetensors file ({error})") from error
    return tensors, metadata


def load_blocks(model: nn.Module, path: str | os.PathLike, blocks: Iterable[str] | None = None,
                names: str | None = None, allow_partial: bool = False) -> BlockLoad:
    """Load ``blocks`` of ``model`` from the safetensors file at ``path`` (see the module doc).

    ``blocks``: the blocks to load (default: every block the file has tensors of). ``names``:
    "module" or "provider" (default: the file's own ``names`` metadata, else "module"). Every
    tensor in the file must belong to the model, and every tensor of each loaded block must be in
    the file with the model's shape (``allow_partial``: missing ones keep their values). Floating
    tensors are converted to the model's dtype. Raises WeightsError, the model unchanged."""
    head = _head(model)
    tensors, metadata = read_blocks(path)
    names = _naming(names if names is not None else metadata.get("names", "module"))
    if names == "provider":
        tensors = from_provider_names(tensors, head.config)
    own = head.state_dict()
    unexpected = sorted(name for name in tensors if name not in own)
    if unexpected:
        raise WeightsError(f"{path}: unexpected tensors (no such tensor in this model): {unexpected}")
    present = {block_of(name) for name in tensors}
    chosen = _blocks_argument(blocks, [b for b in BLOCKS if b in present])
    absent_blocks = [b for b in chosen if b not in present]
    if absent_blocks:
        raise WeightsError(f"{path}: no tensors of the blocks {absent_blocks} (the file has {sorted(present)})")
    wanted = [name for name in own if block_of(name) in chosen]
    missing = [name for name in wanted if name not in tensors]
    if missing and not allow_partial:
        raise WeightsError(f"{path}: missing tensors of the blocks {list(chosen)}: {missing} "
                           f"(allow_partial=True keeps their current values)")
    misshaped = [f"{name}: file {tuple(tensors[name].shape)}, model {tuple(own[name].shape)}"
                 for name in wanted if name in tensors and tensors[name].shape != own[name].shape]
    if misshaped:
        raise WeightsError(f"{path}: shapes differ: {misshaped}")
    undtyped = [f"{name}: file {tensors[name].dtype}, model {own[name].dtype}" for name in wanted
                if name in tensors and tensors[name].dtype != own[name].dtype
                and not (tensors[name].is_floating_point() and own[name].is_floating_point())]
    if undtyped:
        raise WeightsError(f"{path}: dtypes differ: {undtyped}")
    copied = 0
    with torch.no_grad():
        for name in wanted:
            if name in tensors:
                own[name].copy_(tensors[name].to(own[name].dtype))
                copied += 1
    return BlockLoad(str(path), file_sha256(path), chosen, copied, tuple(missing))
