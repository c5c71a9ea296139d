#!/usr/bin/env bash
# count-instructions.sh ELF QEMU-COMMAND...
#
# Builds the icount TCG plugin, finds the image's `inference_begin` and
# `inference_end` marker functions, runs the image under the given QEMU
# command with the plugin, and prints the guest instructions of one inference.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
elf=$1
shift
bin="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | sed -n 's/^host: //p')/bin"
plugin="$here/../target-tools/libicount.so"
mkdir -p "$(dirname "$plugin")"
gcc -O2 -shared -fPIC -o "$plugin" "$here/icount.c"
addr() { "$bin/llvm-nm" "$elf" | awk -v s="$1" '$3 == s { print "0x" $1 }'; }
begin=$(addr inference_begin)
end=$(addr inference_end)
[ -n "$begin" ] && [ -n "$end" ] || { echo "no inference_begin/inference_end markers in $elf" >&2; exit 2; }
# Thumb function symbols carry the interworking bit; translation blocks start at the even address.
begin=$(printf '0x%x' $(( begin & ~1 )))
end=$(printf '0x%x' $(( end & ~1 )))
"$@" -plugin "$plugin,begin=$begin,end=$end" -d plugin -kernel "$elf"
