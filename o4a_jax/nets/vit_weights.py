"""Loading the public DINO ViT weights (a file the user already has) into our ViT's pytree.

The official checkpoint ``dino_deitsmall8_300ep_pretrain.pth`` is a PyTorch state dict; convert
it once where PyTorch is installed, for instance::

    import torch, numpy as np
    sd = torch.load("dino_deitsmall8_300ep_pretrain.pth", map_location="cpu")
    np.savez("dino_deitsmall8.npz", **{k: v.numpy() for k, v in sd.items()})

(or ``safetensors.torch.save_file(sd, "dino_deitsmall8.safetensors")``). Both formats read here
with numpy alone; the safetensors format (an 8-byte little-endian header length, a JSON header
of names, dtypes, shapes and byte offsets, then the raw little-endian buffers) is parsed
directly, so the ``safetensors`` package is not needed.

Names (``{i}`` = block index): ``cls_token`` (1, 1, D), ``pos_embed`` (1, 1 + N, D),
``patch_embed.proj.weight`` (D, 3, p, p) / ``.bias``, ``blocks.{i}.norm1``, ``blocks.{i}.attn.qkv``,
``blocks.{i}.attn.proj``, ``blocks.{i}.norm2``, ``blocks.{i}.mlp.fc1``, ``blocks.{i}.mlp.fc2``
(``.weight`` / ``.bias``), ``norm.weight`` / ``.bias``. PyTorch's Linear weights are (out, in);
ours are (in, out).
"""

from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import ml_dtypes
import numpy as np

from o4a_jax.nets.vit import ViTConfig

_SAFETENSORS_DTYPES = {
    "F64": np.float64,
    "F32": np.float32,
    "F16": np.float16,
    "BF16": ml_dtypes.bfloat16,
    "I64": np.int64,
    "I32": np.int32,
    "I16": np.int16,
    "I8": np.int8,
    "U8": np.uint8,
    "BOOL": np.bool_,
}
# prefixes of full DINO training checkpoints ("teacher" / "student" dicts) and DataParallel
_PREFIXES = ("module.", "backbone.")
_BLOCK_PARTS = {  # ours -> theirs, within one block
    "norm1": "norm1",
    "qkv": "attn.qkv",
    "proj": "attn.proj",
    "norm2": "norm2",
    "fc1": "mlp.fc1",
    "fc2": "mlp.fc2",
}
_NORMS = ("norm1", "norm2")


class WeightsError(ValueError):
    """A weights file lacks a tensor, has one of the wrong shape, or is malformed."""


def read_safetensors(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """All tensors of a ``.safetensors`` file as numpy arrays (numpy only)."""
    path = Path(path)
    raw = path.read_bytes()
    if len(raw) < 8:
        raise WeightsError(f"{path}: too short for a safetensors file")
    (n,) = struct.unpack("<Q", raw[:8])
    if 8 + n > len(raw):
        raise WeightsError(f"{path}: header length {n} runs past the end of the file")
    try:
        header = json.loads(raw[8 : 8 + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise WeightsError(f"{path}: the safetensors header is not JSON ({e})") from e
    buffer = memoryview(raw)[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        if info.get("dtype") not in _SAFETENSORS_DTYPES:
            raise WeightsError(f"{path}: tensor {name!r} has unsupported dtype {info.get('dtype')}")
        dtype = np.dtype(_SAFETENSORS_DTYPES[info["dtype"]])
        begin, end = info["data_offsets"]
        shape = tuple(info["shape"])
        if end - begin != math.prod(shape) * dtype.itemsize or end > len(buffer):
            raise WeightsError(f"{path}: tensor {name!r} offsets {begin}:{end} do not fit {shape}")
        out[name] = np.frombuffer(buffer[begin:end], dtype.newbyteorder("<")).reshape(shape).copy()
    return out


def write_safetensors(path: str | os.PathLike, tensors: dict[str, np.ndarray]) -> None:
    """Writes numpy arrays as a ``.safetensors`` file (what :func:`read_safetensors` reads)."""
    names = {np.dtype(v): k for k, v in _SAFETENSORS_DTYPES.items()}
    header, chunks, offset = {}, [], 0
    for name, array in tensors.items():
        array = np.ascontiguousarray(array)
        if array.dtype not in names:
            raise WeightsError(f"tensor {name!r}: dtype {array.dtype} has no safetensors code")
        data = array.astype(array.dtype.newbyteorder("<")).tobytes()
        header[name] = {
            "dtype": names[array.dtype],
            "shape": list(array.shape),
            "data_offsets": [offset, offset + len(data)],
        }
        chunks.append(data)
        offset += len(data)
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)  # the format aligns the buffer to 8 bytes
    Path(path).write_bytes(struct.pack("<Q", len(text)) + text + b"".join(chunks))


def read_state_dict(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A state dict from ``.safetensors`` or ``.npz`` (``allow_pickle=False``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    if path.suffix == ".safetensors":
        return read_safetensors(path)
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    raise WeightsError(f"{path}: expected a .safetensors or .npz file (convert .pth first)")


def _strip_prefixes(state: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    for prefix in _PREFIXES:
        if "cls_token" not in state and any(k.startswith(prefix) for k in state):
            state = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
    return state


def expected_shapes(config: ViTConfig, num_patches: int) -> dict[str, tuple[int, ...]]:
    """The official names and shapes of a ViT's state dict (``num_blocks`` blocks)."""
    d, p, m = config.width, config.patch, config.mlp_dim
    shapes = {
        "cls_token": (1, 1, d),
        "pos_embed": (1, 1 + num_patches, d),
        "patch_embed.proj.weight": (d, 3, p, p),
        "patch_embed.proj.bias": (d,),
        "norm.weight": (d,),
        "norm.bias": (d,),
    }
    linear = {"qkv": (3 * d, d), "proj": (d, d), "fc1": (m, d), "fc2": (d, m)}
    for i in range(config.num_blocks):
        for ours, theirs in _BLOCK_PARTS.items():
            out_dim = d if ours in _NORMS else linear[ours][0]
            shapes[f"blocks.{i}.{theirs}.weight"] = (d,) if ours in _NORMS else linear[ours]
            shapes[f"blocks.{i}.{theirs}.bias"] = (out_dim,)
    return shapes


def params_from_state_dict(state: dict[str, np.ndarray], config: ViTConfig) -> dict:
    """Our ViT ``params`` from an official state dict.

    Blocks past ``config.num_blocks`` are dropped (the truncation); the position grid of the
    file must equal ``config.pos_grid``. Keys of DINO's projection head (``head.*``) and of
    later blocks are ignored; any other unknown key is an error, as are missing or mis-shaped
    tensors.

    Raises:
      WeightsError: naming every missing, mis-shaped or unexpected tensor.
    """
    state = _strip_prefixes(dict(state))
    rows, cols = config.pos_grid
    expect = expected_shapes(config, rows * cols)
    missing = [k for k in expect if k not in state]
    wrong = [
        f"{k}: {tuple(np.shape(state[k]))} (expected {s})"
        for k, s in expect.items()
        if k in state and tuple(np.shape(state[k])) != s
    ]

    def ignorable(k):
        if k.startswith("head."):
            return True
        parts = k.split(".")
        return parts[0] == "blocks" and parts[1].isdigit() and int(parts[1]) >= config.num_blocks

    unexpected = [k for k in state if k not in expect and not ignorable(k)]
    problems = []
    if missing:
        problems.append(f"missing {missing}")
    if wrong:
        problems.append(f"wrong shapes {wrong}")
    if unexpected:
        problems.append(f"unexpected {unexpected}")
    if problems:
        hint = ""
        if "pos_embed" in state and any("pos_embed" in w for w in wrong):
            n = np.shape(state["pos_embed"])[1] - 1
            hint = f" (the file's position grid has {n} patches; set ViTConfig.pos_grid)"
        raise WeightsError("ViT state dict: " + "; ".join(problems) + hint)

    def f32(k):
        return np.asarray(state[k], np.float32)

    params = {
        "cls_token": f32("cls_token").reshape(-1),
        "pos_embed": f32("pos_embed")[0],
        "patch_embed": {
            "kernel": f32("patch_embed.proj.weight").transpose(2, 3, 1, 0),
            "bias": f32("patch_embed.proj.bias"),
        },
        "norm": {"scale": f32("norm.weight"), "bias": f32("norm.bias")},
    }
    for i in range(config.num_blocks):
        block = {}
        for ours, theirs in _BLOCK_PARTS.items():
            w, b = f32(f"blocks.{i}.{theirs}.weight"), f32(f"blocks.{i}.{theirs}.bias")
            block[ours] = {"scale": w, "bias": b} if ours in _NORMS else {"kernel": w.T, "bias": b}
        params[f"block_{i}"] = block
    return params


def state_dict_from_params(params: dict, config: ViTConfig) -> dict[str, np.ndarray]:
    """The inverse of :func:`params_from_state_dict` (official names, PyTorch layouts)."""
    state = {
        "cls_token": np.asarray(params["cls_token"]).reshape(1, 1, -1),
        "pos_embed": np.asarray(params["pos_embed"])[None],
        "patch_embed.proj.weight": np.transpose(params["patch_embed"]["kernel"], (3, 2, 0, 1)),
        "patch_embed.proj.bias": np.asarray(params["patch_embed"]["bias"]),
        "norm.weight": np.asarray(params["norm"]["scale"]),
        "norm.bias": np.asarray(params["norm"]["bias"]),
    }
    for i in range(config.num_blocks):
        for ours, theirs in _BLOCK_PARTS.items():
            leaf = params[f"block_{i}"][ours]
            w = leaf["scale"] if ours in _NORMS else np.asarray(leaf["kernel"]).T
            state[f"blocks.{i}.{theirs}.weight"] = np.asarray(w)
            state[f"blocks.{i}.{theirs}.bias"] = np.asarray(leaf["bias"])
    return state


def load_dino_vit(path: str | os.PathLike, config: ViTConfig | None = None) -> dict:
    """``{"params": ...}`` for :func:`o4a_jax.nets.vit.make_vit` from a DINO weights file
    (``config`` defaults to ViT-S/8 on DINO's 28x28 position grid)."""
    config = config or ViTConfig()
    return {"params": params_from_state_dict(read_state_dict(path), config)}
