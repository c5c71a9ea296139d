"""Inlined frames of code addresses, for profile-instructions.sh and
profile-layers.sh: `frames(a2l, elf, pcs)` runs addr2line once for all of
`pcs` and returns, per address, its (function, file:line) frames, innermost
first."""
import subprocess


def frames(a2l, elf, pcs):
    pcs = list(pcs)
    text = subprocess.run(
        [a2l, "-e", elf, "-f", "-i", "-C", "-a"],
        input="".join(f"{pc:#x}\n" for pc in pcs),
        capture_output=True,
        text=True,
        check=True,
    ).stdout.splitlines()
    out, pc, i = {}, None, 0
    while i < len(text):
        if text[i].startswith("0x"):
            pc = int(text[i], 16)
            out[pc] = []
            i += 1
        else:
            out[pc].append((text[i], text[i + 1] if i + 1 < len(text) else ""))
            i += 2
    return out
