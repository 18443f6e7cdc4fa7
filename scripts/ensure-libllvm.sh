#!/usr/bin/env bash
# Make sure Dr.Jit's LLVM backend will find a usable libLLVM (16 or newer; 19 is tested).
# LLVM 14 is refused by Dr.Jit and LLVM 15 aborts the process on NaN-propagating min/max.
# Installs Debian's libllvm19 when running as root, otherwise prints the command to run.
# CATPOSE_LIBLLVM_DIRS overrides the folders searched; CATPOSE_NO_APT=1 never installs.
set -euo pipefail

usable() {  # $1 = path of a libLLVM shared object; true when its major version is >= 16
    local name major
    name=$(basename "$(readlink -f "$1")")
    major=$(sed -nE 's/^libLLVM(-([0-9]+)|\.so\.([0-9]+)).*/\2\3/p' <<<"$name")
    [ -n "$major" ] && [ "$major" -ge 16 ]
}

if [ -n "${DRJIT_LIBLLVM_PATH:-}" ]; then
    if [ -f "$DRJIT_LIBLLVM_PATH" ]; then exit 0; fi
    echo "DRJIT_LIBLLVM_PATH=$DRJIT_LIBLLVM_PATH does not exist; unset it or point it at libLLVM-19.so" >&2
    exit 1
fi

dirs=${CATPOSE_LIBLLVM_DIRS:-"/usr/lib/$(uname -m)-linux-gnu $(echo /usr/lib/llvm-*/lib)"}
for dir in $dirs; do
  for lib in "$dir"/libLLVM*.so*; do
    [ -e "$lib" ] || continue
    if usable "$lib"; then exit 0; fi
  done
done

echo "No usable libLLVM (>= 16) found; Dr.Jit's LLVM backend needs libLLVM 19." >&2
if [ "$(id -u)" -eq 0 ] && [ -z "${CATPOSE_NO_APT:-}" ] && command -v apt-get >/dev/null 2>&1; then
    echo "Installing Debian's libllvm19 ..." >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null
    echo "libllvm19 installed." >&2
else
    echo "Run:  sudo apt-get update && sudo apt-get install -y libllvm19" >&2
    echo "(or set DRJIT_LIBLLVM_PATH to a libLLVM.so of version 16 or newer)" >&2
    exit 1
fi
