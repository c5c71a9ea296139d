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
plugin="$here/../target-tools/libicount.so"
mkdir -p "$(dirname "$plugin")"
gcc -O2 -shared -fPIC -o "$plugin" "$here/icount.c"
. "$here/markers.sh"
markers "$elf"
"$@" -plugin "$plugin,begin=$begin,end=$end" -d plugin -kernel "$elf"
