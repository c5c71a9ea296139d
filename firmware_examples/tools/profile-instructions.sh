#!/usr/bin/env bash
# profile-instructions.sh ELF TOP QEMU-COMMAND...
#
# Where the guest instructions of one inference go, deterministically: runs
# the image under the given QEMU command with the tbprof.c plugin (executions
# of each translation block between the image's inference_begin and
# inference_end markers), gives each block's instructions to the function and
# source line of its first instruction, and prints the TOP runtime functions
# and source lines (the innermost inlined frame in runtime/src) with their
# share of the total. Needs the image's line tables: build it with
# CARGO_PROFILE_RELEASE_DEBUG=line-tables-only (debug info changes no code, so
# the total is count-instructions.sh's) and an addr2line for its architecture
# (llvm-addr2line, or aarch64-linux-gnu-addr2line for aarch64 images).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
elf=$1
top=$2
shift 2
a2l=$(command -v llvm-addr2line || command -v aarch64-linux-gnu-addr2line || true)
[ -n "$a2l" ] || { echo "no llvm-addr2line or aarch64-linux-gnu-addr2line" >&2; exit 2; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
gcc -O2 -shared -fPIC -o "$work/libtbprof.so" "$here/tbprof.c"
. "$here/markers.sh"
markers "$elf"
"$@" -plugin "$work/libtbprof.so,begin=$begin,end=$end,out=$work/blocks.txt" -d plugin -kernel "$elf" >/dev/null
python3 - "$here" "$a2l" "$elf" "$top" "$work/blocks.txt" <<'PY'
import collections, re, sys
sys.path.insert(0, sys.argv[1])
from frames import frames as frames_of
a2l, elf, top, blocks = sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
insns = collections.Counter()
for line in open(blocks):
    pc, n, runs = line.split()
    insns[int(pc, 16)] += int(n) * int(runs)
total = sum(insns.values())
frames = frames_of(a2l, elf, insns)
by_fn, by_line = collections.Counter(), collections.Counter()
for pc, n in insns.items():
    fr = frames.get(pc) or [("?", "?")]
    inner = next(((f, l) for f, l in fr if "/runtime/src/" in l), None)
    if inner:
        by_fn[inner[0]] += n
        by_line[re.sub(r" .*", "", inner[1].split("/runtime/src/")[1])] += n
    else:
        by_fn[fr[-1][0]] += n
        by_line["(outside runtime/src) " + fr[-1][0]] += n
print(f"profile: {total} guest instructions between begin and end")
for title, table in (("by function (innermost runtime frame)", by_fn), ("by source line", by_line)):
    print(title + ":")
    for k, v in table.most_common(top):
        print(f"  {100 * v / total:6.2f} %  {v:12d}  {k[:110]}")
PY
