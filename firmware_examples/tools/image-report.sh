#!/usr/bin/env bash
# image-report.sh ELF REGION=ORIGIN:LENGTH...
#
# Prints the image's sections grouped by memory region (text = code, rodata =
# read-only data incl. weights, data, bss incl. the arena, stack) and fails if
# the image contains any panic machinery or allocator: the images are linked
# with LTO and a panic handler that is only kept if some panic is reachable,
# so the absence of `rust_begin_unwind` and `core::panicking::*` proves that
# no panic is reachable, and no `__rust_alloc`/`__rg_alloc` that no heap exists.
set -euo pipefail
elf=$1
shift
bin="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | sed -n 's/^host: //p')/bin"
[ -x "$bin/llvm-readobj" ] || { echo "llvm-tools missing: rustup component add llvm-tools" >&2; exit 2; }

echo "image: $elf"
"$bin/llvm-readobj" --elf-output-style=GNU -S --wide "$elf" | awk -v regions="$*" '
    function num(s,  i, c, v, base) {
        s = tolower(s); base = 10
        if (s ~ /^0x/) { s = substr(s, 3); base = 16 }
        v = 0
        for (i = 1; i <= length(s); i++) { c = index("0123456789abcdef", substr(s, i, 1)) - 1; v = v * base + c }
        return v
    }
    function size(s) { if (s ~ /M$/) return num(substr(s, 1, length(s) - 1)) * 1048576; if (s ~ /K$/) return num(substr(s, 1, length(s) - 1)) * 1024; return num(s) }
    BEGIN {
        n = split(regions, r, " ")
        for (i = 1; i <= n; i++) { split(r[i], kv, "[=:]"); name[i] = kv[1]; lo[i] = num(kv[2]); hi[i] = lo[i] + size(kv[3]); cap[i] = size(kv[3]) }
        printf "%-10s %-12s %10s %10s %10s %10s %10s\n", "region", "capacity", "text", "rodata", "data", "bss", "stack"
    }
    $0 ~ /^ *\[ *[0-9]+\]/ {
        sub(/^ *\[ *[0-9]+\] */, "")
        sec = $1; addr = num("0x" $3); sz = num("0x" $5); flags = $7
        if (sz == 0 || flags !~ /A/) next
        kind = (sec ~ /stack/) ? "stack" : (flags ~ /X/) ? "text" : (sec ~ /bss|uninit/ || $2 == "NOBITS") ? "bss" : (flags ~ /W/) ? "data" : "rodata"
        for (i = 1; i <= n; i++) if (addr >= lo[i] && addr < hi[i]) { used[i, kind] += sz; total[i] += sz }
    }
    END {
        for (i = 1; i <= n; i++)
            printf "%-10s %-12d %10d %10d %10d %10d %10d  (%.1f %% used)\n", name[i], cap[i], used[i, "text"], used[i, "rodata"], used[i, "data"], used[i, "bss"], used[i, "stack"], 100 * total[i] / cap[i]
    }'

bad=$("$bin/llvm-nm" -C "$elf" | grep -E 'rust_begin_unwind|core::panicking|__rust_alloc|__rg_alloc|__rdl_alloc' || true)
if [ -n "$bad" ]; then
    echo "FAIL: panic or allocator symbols present:"
    echo "$bad"
    exit 1
fi
echo "no panic handler, no core::panicking, no allocator: no panic is reachable and no heap exists"
