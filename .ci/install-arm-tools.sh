#!/usr/bin/env bash
# Installs what the ARM checks need: rustup targets, the aarch64 cross gcc
# and libc, and QEMU 10 (user mode and system mode) from bookworm-backports.
# Backports come through a private apt configuration, so /etc is untouched
# and the preinstalled qemu-utils (itself from backports) is kept.
set -euo pipefail

rustup target add aarch64-unknown-linux-gnu aarch64-unknown-none thumbv7em-none-eabihf
rustup component add llvm-tools

need=()
command -v aarch64-linux-gnu-gcc >/dev/null || need+=(gcc-aarch64-linux-gnu libc6-dev-arm64-cross)
command -v qemu-aarch64 >/dev/null || need+=(qemu-user)
command -v qemu-system-aarch64 >/dev/null || need+=(qemu-system-arm)
[ ${#need[@]} -eq 0 ] && exit 0

sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
apt_dir=$(mktemp -d)
mkdir -p "$apt_dir/lists/partial" "$apt_dir/cache/archives/partial" "$apt_dir/sources.list.d"
cat > "$apt_dir/sources.list.d/bookworm.sources" <<SOURCES
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm bookworm-updates bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SOURCES
apt_opts=(
    -o "Dir::Etc::sourcelist=/dev/null"
    -o "Dir::Etc::sourceparts=$apt_dir/sources.list.d"
    -o "Dir::State::Lists=$apt_dir/lists"
    -o "Dir::Cache=$apt_dir/cache"
)
$sudo apt-get "${apt_opts[@]}" update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get "${apt_opts[@]}" install -y -qq -t bookworm-backports --no-install-recommends "${need[@]}"
rm -rf "$apt_dir"
