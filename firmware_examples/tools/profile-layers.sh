#!/usr/bin/env bash
# profile-layers.sh ELF TOP QEMU-COMMAND...
#
# Where the guest instructions of one inference go, layer by layer: runs the
# image under the given QEMU command with the tbprof.c plugin in its call-site
# mode, which gives every instruction between the inference markers to the
# layer call of the generated `kernel::run` in progress, maps each call site to its line of the
# generated kernel source, and prints the TOP calls (count, share, line, the
# layer's parameters) and the totals per kind of layer (calls, count). Needs
# the image's line tables (build it with
# CARGO_PROFILE_RELEASE_DEBUG=line-tables-only; the total is then
# count-instructions.sh's) and an addr2line for its architecture.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
elf=$1
top=$2
shift 2
a2l=$(command -v llvm-addr2line || command -v aarch64-linux-gnu-addr2line || true)
[ -n "$a2l" ] || { echo "no llvm-addr2line or aarch64-linux-gnu-addr2line" >&2; exit 2; }
bin="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | sed -n 's/^host: //p')/bin"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
gcc -O2 -shared -fPIC -o "$work/libtbprof.so" "$here/tbprof.c"
. "$here/markers.sh"
markers "$elf"
# The generated `kernel::run`: its address range (the Thumb bit cleared).
read -r lo size < <("$bin/llvm-nm" -S "$elf" | awk '$4 ~ /6kernel3run/ { print "0x" $1, "0x" $2; exit }')
[ -n "${lo:-}" ] || { echo "no kernel::run in $elf" >&2; exit 2; }
lo=$(printf '0x%x' $(( lo & ~1 )))
hi=$(printf '0x%x' $(( lo + size )))
"$@" -plugin "$work/libtbprof.so,begin=$begin,end=$end,out=$work/blocks.txt,lo=$lo,hi=$hi,sites=$work/sites.txt" \
    -d plugin -kernel "$elf" >/dev/null
python3 - "$here" "$a2l" "$elf" "$top" "$work/sites.txt" <<'PY'
import collections, re, sys
sys.path.insert(0, sys.argv[1])
from frames import frames as frames_of
a2l, elf, top, sites = sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
counts = {}
for line in open(sites):
    pc, n = line.split()
    counts[int(pc, 16)] = int(n)
total = sum(counts.values())
# The outermost frame in the generated kernel.rs is the layer call.
frames = frames_of(a2l, elf, counts)
sources = {}
def source(path):
    if path not in sources:
        try:
            sources[path] = open(path).read().splitlines()
        except OSError:
            sources[path] = []
    return sources[path]
def layer_line(path, num):
    """The line of the `const P: TYPE = ...;` that the code at line `num` belongs to."""
    src = source(path)
    j = min(num, len(src)) - 1
    while j >= 0 and "const P:" not in src[j]:
        j -= 1
    return j
by_layer = collections.Counter()
for pc, n in counts.items():
    loc = next((l for _, l in reversed(frames.get(pc, [])) if re.search(r"/kernel\.rs:\d+", l)), None)
    if loc is None:
        by_layer[("", -1)] += n
        continue
    path, num = re.match(r"(.*kernel\.rs):(\d+)", loc).groups()
    by_layer[(path, layer_line(path, int(num)))] += n
def describe(path, j):
    """The layer's kind and parameters, shortened."""
    src = source(path)
    if j < 0 or j >= len(src):
        return "(outside a layer call)", ""
    m = re.search(r"const P: (?:rt::)?([\w:]+) = (?:rt::)?[\w:]+ (\{.*\});", src[j])
    if not m:
        return "?", ""
    kind, body = m.groups()
    if kind == "conv::Conv" and any("conv_transpose" in l for l in src[j + 1:j + 3]):
        kind = "conv::Conv (transposed)"
    body = re.sub(r"rt::(conv::)?|batch: 1, |layout: WeightLayout::Blocked|dilation: \[1, 1, 1\], ", "", body)
    return kind, body
print(f"layers: {total} guest instructions between begin and end")
print("by layer call (line of the generated kernel source):")
kinds, calls = collections.Counter(), collections.Counter()
for (path, j), n in by_layer.items():
    kind = describe(path, j)[0]
    kinds[kind] += n
    calls[kind] += 1
for (path, j), n in by_layer.most_common(top):
    kind, body = describe(path, j)
    print(f"  {100 * n / total:6.2f} %  {n:12d}  line {j + 1:5d}  {kind} {body[:150]}")
print("by kind of layer (calls):")
for kind, n in kinds.most_common():
    print(f"  {100 * n / total:6.2f} %  {n:12d}  {calls[kind]:4d}  {kind}")
PY
