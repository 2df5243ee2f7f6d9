"""Arithmetic precision of the learner: `--precision auto|fp32|bf16`, and the bf16 compute copy.

In bf16 the float32 network stays the master copy (Adam updates it, checkpoints save it) and a
`ComputeCopy` of it does the forward and backward passes in bfloat16:

- every layer's weights are bf16 except the output layers (`network.OutputLinear`), which stay
  float32 so that Q-values are not rounded to bf16's 8 significant bits;
- the Atari network's input division by 255 is folded into the first convolution's weights
  (W' = W / 255), so uint8 frames enter as exact bf16 integers with no division pass; its
  gradient is unfolded on the way back (dL/dW = dL/dW' / 255);
- `pull()` casts the master weights into the copy after each optimizer step, `push_grads()`
  writes the copy's gradients into the master's float32 `.grad`.
"""

from __future__ import annotations

import copy
import os

import torch
from torch import nn

from dqfd.config import PRECISIONS
from dqfd.network import AtariQNetwork, OutputLinear

# what `auto` resolves to: the precisions a learner computes in, and their dtypes
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}
# oneDNN instruction sets (ONEDNN_MAX_CPU_ISA) below avx512_core_bf16: capped at one of them,
# oneDNN emulates bf16 convolutions (measured: 50-75x slower than with the CPU's bf16 units)
ONEDNN_BELOW_BF16 = ("SSE41", "AVX", "AVX2", "AVX2_VNNI", "AVX2_VNNI_2", "AVX512_CORE",
                     "AVX512_CORE_VNNI")  # fmt: skip


def bf16_support(device: torch.device) -> tuple[bool, str]:
    """Whether `device` has bf16 matrix units, and what says so."""
    if device.type == "cuda":
        name = torch.cuda.get_device_name(device)
        if torch.cuda.is_bf16_supported():
            return True, f"{name} supports bf16"
        return False, f"{name} has no bf16 support"
    cpu = getattr(torch, "cpu", None)
    amx = bool(getattr(cpu, "_is_amx_tile_supported", lambda: False)())
    avx = bool(getattr(cpu, "_is_avx512_bf16_supported", lambda: False)())
    if amx or avx:
        units = " and ".join(n for n, ok in (("AMX", amx), ("AVX512-BF16", avx)) if ok)
        for var in ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"):
            if os.environ.get(var, "").upper() in ONEDNN_BELOW_BF16:
                return False, (f"this CPU has {units}, but {var}={os.environ[var]} keeps oneDNN "
                               "from them (bf16 would be emulated, slower)")  # fmt: skip
        return True, f"this CPU has {units}"
    return False, "this CPU has neither AMX nor AVX512-BF16 (bf16 would be emulated, slower)"


def resolve_precision(name: str, device: torch.device, frames: bool = True) -> tuple[str, str]:
    """`auto|fp32|bf16` -> (`fp32` or `bf16`, why). `auto` is bf16 for the convolutional
    network of frame observations where `device` has bf16 matrix support, else fp32; the small
    MLP of vector observations stays fp32 (on the CPU bf16 makes its update about 1.3x slower:
    its time goes to per-layer overheads, not to matrix products)."""
    match name:
        case "fp32" | "bf16":
            return name, f"--precision {name}"
        case "auto":
            device = torch.device(device)
            ok, why = bf16_support(device)
            if ok and not frames and device.type == "cpu":
                return "fp32", f"auto: {why}, but the vector-observation MLP is faster in fp32"
            return ("bf16" if ok else "fp32"), f"auto: {why}"
    raise ValueError(f"unknown precision {name!r}; known: {', '.join(PRECISIONS)}")


class ComputeCopy:
    """A copy of the float32 `master` network that computes in `dtype` (see the module)."""

    def __init__(self, master: nn.Module, dtype: torch.dtype = torch.bfloat16):
        self.master, self.dtype = master, dtype
        self.net = copy.deepcopy(master)
        keep = {id(p) for m in self.net.modules() if isinstance(m, OutputLinear)
                for p in m.parameters()}  # fmt: skip
        with torch.no_grad():
            for p in self.net.parameters():
                if id(p) not in keep:
                    p.data = p.data.to(dtype)
        self.divisor = 1.0
        if isinstance(self.net, AtariQNetwork):  # fold the /255 into the first convolution
            self.divisor = self.net.input_divisor
            self.net.input_divisor = 1.0
        self._master = list(master.parameters())
        self._copy = list(self.net.parameters())
        self._first = self.net.torso[0].weight if self.divisor != 1.0 else None
        self._first_master = master.torso[0].weight if self.divisor != 1.0 else None
        self.pull()

    @torch.no_grad()
    def pull(self) -> None:
        """Cast the master's weights into the copy."""
        torch._foreach_copy_(self._copy, self._master)
        if self._first is not None:
            self._first.copy_(self._first_master / self.divisor)

    @torch.no_grad()
    def push_grads(self) -> None:
        """Write the copy's gradients into the master's float32 `.grad` (allocated once)."""
        for p in self._master:
            if p.grad is None:
                p.grad = torch.zeros_like(p)
        grads = [c.grad if c.grad is not None else torch.zeros_like(c) for c in self._copy]
        torch._foreach_copy_([p.grad for p in self._master], grads)
        if self._first is not None:
            self._first_master.grad.div_(self.divisor)
