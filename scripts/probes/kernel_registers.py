"""Issue 39: the registers, the spills and the resident warps of the fused sweep's variants on a CUDA card, read from
the cubins NVRTC makes for it here (Warp compiles for an architecture without a GPU: `wp.compile_aot_module`).

    python3 scripts/probes/kernel_registers.py [--arch 90] [--variants lean,lean:r80,lean:b256:m3:s]

A VBD sweep thread gathers its neighbours' positions and walks the adjacency lists; with few warps resident an SM
waits on those loads. The registers a thread needs set how many warps fit: an SM has 65 536 registers, allocated
256 a warp at a time, and holds whole blocks. Prints, per variant (fused_sweep_probe.py's names: `fused` or `lean`
bending, `:bN` threads a block, `:rN` a register cap, `:mN` launch bounds of N blocks an SM, `:s` spills to shared
memory), the registers a thread, the bytes of local-memory stack a thread (spills), the shared memory a block and
the warps an SM holds. It does not time anything: scripts/probes/fused_sweep_probe.py does, on a GPU."""

from __future__ import annotations

import argparse
import glob
import os
import struct
import sys
import tempfile

import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from sim.fused_sweep import make_fused_kernel  # noqa: E402
from sim.newton_compat import vbd_kernels as vbd  # noqa: E402
from sim.settings import SettleSettings, SweepLaunch  # noqa: E402

REGISTERS_PER_SM = 65536
MAX_WARPS_PER_SM = 64
MAX_BLOCKS_PER_SM = 32
SHARED_PER_SM, SHARED_RESERVED_PER_BLOCK = 228 * 1024, 1024  # sm_90: usable shared memory, the driver's share a block
EIATTR_REGCOUNT, EIATTR_MIN_STACK_SIZE = 0x2F, 0x12  # .nv.info attributes: (function symbol, value) pairs


def _sections(data: bytes) -> list[tuple[str, int, int]]:
    """(name, offset, size) of each section of an ELF64 file."""
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    heads = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
    names_at = heads[shstrndx][4]
    out = []
    for h in heads:
        start = names_at + h[0]
        out.append((data[start:data.index(b"\0", start)].decode(), h[4], h[5]))
    return out


def _attributes(blob: bytes) -> dict[int, list]:
    """The .nv.info section's attribute records: format byte, attribute byte, then the format's payload."""
    i, attrs = 0, {}
    while i + 2 <= len(blob):
        fmt, attr = blob[i], blob[i + 1]
        i += 2
        if fmt == 1:  # no value
            val = None
        elif fmt == 2:  # one byte
            val, i = blob[i], i + 1
        elif fmt == 3:  # two bytes
            val, i = struct.unpack_from("<H", blob, i)[0], i + 2
        elif fmt == 4:  # sized
            n = struct.unpack_from("<H", blob, i)[0]
            val, i = blob[i + 2:i + 2 + n], i + 2 + n
        else:
            raise ValueError(f"unknown .nv.info record format {fmt}")
        attrs.setdefault(attr, []).append(val)
    return attrs


def cubin_usage(path: str) -> tuple[int, int, int]:
    """(registers a thread, local-memory stack bytes a thread, static shared memory bytes a block) of the one
    kernel in a cubin."""
    data = open(path, "rb").read()
    sections = _sections(data)
    shared = sum(size for name, _, size in sections if name.startswith(".nv.shared."))
    for name, off, size in sections:
        if name == ".nv.info":
            a = _attributes(data[off:off + size])
            regs = [struct.unpack_from("<II", v)[1] for v in a.get(EIATTR_REGCOUNT, [])]
            stack = [struct.unpack_from("<II", v)[1] for v in a.get(EIATTR_MIN_STACK_SIZE, [])]
            if len(regs) != 1:
                raise ValueError(f"{path}: expected one kernel's register count, found {len(regs)}")
            return regs[0], max(stack, default=0), shared
    raise ValueError(f"{path}: no .nv.info section")


def resident_warps(registers: int, block_dim: int, shared: int = 0) -> int:
    """Warps an SM of compute capability 9.0 holds for a kernel of `registers` a thread and `shared` bytes of
    shared memory a block, at `block_dim` threads a block."""
    per_warp = -(-registers * 32 // 256) * 256
    warps_per_block = -(-block_dim // 32)
    blocks = min(REGISTERS_PER_SM // (per_warp * warps_per_block), MAX_BLOCKS_PER_SM,
                 MAX_WARPS_PER_SM // warps_per_block)
    if shared:
        blocks = min(blocks, SHARED_PER_SM // (shared + SHARED_RESERVED_PER_BLOCK))
    return blocks * warps_per_block


def kernel_usage(kernel, arch: int = 90) -> tuple[int, int, int]:
    """(registers, spill stack bytes, shared bytes a block) of a kernel in a module of its own, compiled for
    `arch`."""
    with tempfile.TemporaryDirectory() as d:
        wp.compile_aot_module(kernel.module, arch=arch, module_dir=d, use_ptx=False)
        (cubin,) = glob.glob(os.path.join(d, "*.cubin"))
        return cubin_usage(cubin)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", type=int, default=90, help="compute capability x 10 (90: H100 and H200)")
    ap.add_argument("--variants", default="fused,fused:b128,lean:b256,lean,lean:r80,lean:r64,lean:b256:m3,"
                                          "lean:b256:m3:s,lean:m6:s,lean:b256:m4:s,lean:m8:s")
    args = ap.parse_args()
    wp.config.quiet = True
    wp.init()
    print("| variant | registers | spill stack (bytes) | shared a block (bytes) | warps an SM |")
    print("| --- | --- | --- | --- | --- |")
    for name in args.variants.split(","):
        lean, launch = parse_variant(name)
        if lean is None:
            continue
        k = make_fused_kernel(6436, 8, lean, launch)
        wp.set_module_options({"fast_math": wp.get_module_options(vbd)["fast_math"]}, module=k.module)
        regs, stack, shared = kernel_usage(k, args.arch)
        print(f"| {name} | {regs} | {stack} | {shared} | {resident_warps(regs, launch.block_dim, shared)} |",
              flush=True)
    return 0


def parse_variant(name: str) -> tuple[bool | None, SweepLaunch]:
    """'lean:b128:r80' -> (lean bending, its SweepLaunch); 'newton' -> (None, ...): Newton's colour loop. Without
    :bN a variant takes the settle's default threads a block."""
    kind, *opts = name.split(":")
    if kind not in ("newton", "fused", "lean"):
        raise SystemExit(f"unknown variant {name!r}: newton, fused or lean, with :bN, :rN, :mN and :s")
    fields = {"block_dim": SettleSettings().sweep_block_dim}
    for o in opts:
        if o == "s":
            fields["shared_spill"] = True
        elif o[:1] in ("b", "r", "m") and o[1:].isdigit():
            fields[{"b": "block_dim", "r": "max_registers", "m": "min_blocks"}[o[0]]] = int(o[1:])
        else:
            raise SystemExit(f"unknown option {o!r} in {name!r}: :bN threads a block, :rN a register cap, :mN "
                             f"launch bounds of N blocks an SM, :s spills to shared memory")
    return (None if kind == "newton" else kind == "lean"), SweepLaunch(**fields)


if __name__ == "__main__":
    sys.exit(main())
