# Sourced by count-instructions.sh and profile-instructions.sh: sets `begin`
# and `end` to the addresses of the image `$1`'s inference_begin and
# inference_end marker functions (exits if it has none).
markers() {
    local bin
    bin="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | sed -n 's/^host: //p')/bin"
    addr() { "$bin/llvm-nm" "$1" | awk -v s="$2" '$3 == s { print "0x" $1 }'; }
    begin=$(addr "$1" inference_begin)
    end=$(addr "$1" inference_end)
    [ -n "$begin" ] && [ -n "$end" ] || { echo "no inference_begin/inference_end markers in $1" >&2; exit 2; }
    # Thumb function symbols carry the interworking bit; translation blocks start at the even address.
    begin=$(printf '0x%x' $(( begin & ~1 )))
    end=$(printf '0x%x' $(( end & ~1 )))
}
