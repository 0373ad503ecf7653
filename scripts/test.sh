#!/usr/bin/env bash
# The whole test suite, from a fresh clone on a fresh machine (README: "Run the tests").
#
# It installs what it needs (rustup target, Debian packages) and then builds and tests
# everything: the protocol crate for the MCU target, the joint firmware (real and QEMU
# variants, built once), the legacy PIC firmware, and the workspace's tests, which include the
# system tests against six QEMU boards and six gpsim PIC boards.
#
# Nothing is skipped: a missing tool is an error. Under CI=true that is also the rule.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

# each step says when it started, in seconds since the script did (bash's SECONDS)
step() { printf '\n==> %s (at %ds)\n' "$*" "$SECONDS"; }
die() { printf 'error: %s\n' "$*" >&2; exit 1; }

# --- tools -------------------------------------------------------------------------------
# chromium and chromium-driver: the station's page is tested in a headless browser.
APT_PACKAGES=(qemu-system-arm gputils gpsim gpsim-dev libglib2.0-dev g++ make pkg-config binutils
  chromium chromium-driver)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep "install ok installed" >/dev/null || missing+=("$p")
done
if ((${#missing[@]})); then
  step "installing Debian packages: ${missing[*]}"
  sudo_=""
  [ "$(id -u)" -eq 0 ] || sudo_="sudo"
  $sudo_ apt-get update -qq || die "apt-get update failed; cannot install ${missing[*]}"
  DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq "${missing[@]}" \
    || die "could not install ${missing[*]} (needed by the QEMU, gpsim and browser tests)"
fi
for t in qemu-system-arm gpasm gpsim g++ make pkg-config mkfifo readelf chromium chromedriver; do
  command -v "$t" >/dev/null || die "$t not found after installing packages"
done
if ! rustup target list --installed | grep -x thumbv7em-none-eabihf >/dev/null; then
  step "adding the rustup target thumbv7em-none-eabihf"
  rustup target add thumbv7em-none-eabihf || die "rustup could not add thumbv7em-none-eabihf"
fi

if ! command -v flip-link >/dev/null; then
  step "installing flip-link (the firmware's linker: stack overflow protection)"
  cargo install flip-link --locked || die "cargo could not install flip-link"
fi
command -v flip-link >/dev/null || die "flip-link not found after installing it (is ~/.cargo/bin on PATH?)"

# --- static checks -----------------------------------------------------------------------
step "cargo fmt --check"
cargo fmt --all -- --check || die "unformatted files: run cargo fmt --all"

step "protocol crate for the MCU (thumbv7em-none-eabihf, no_std)"
cargo build -p protocol --target thumbv7em-none-eabihf
cargo build -p joint-fw --target thumbv7em-none-eabihf

# --- firmware, built once ----------------------------------------------------------------
step "joint firmware (STM32F405): real-board and QEMU builds of one release ELF each"
(
  cd joint-fw/stm32f405
  cargo build --release
  cargo build --release --features qemu --target-dir target/qemu
)
# flip-link's layout: the stack grows down from below .data/.bss to the start of SRAM, so an
# overflow faults instead of overwriting state.
for elf in joint-fw/stm32f405/target/thumbv7em-none-eabihf/release/joint-fw \
           joint-fw/stm32f405/target/qemu/thumbv7em-none-eabihf/release/joint-fw; do
  # grep reads the whole table (no -q): a grep that quits at the first match can kill readelf
  # with SIGPIPE, which pipefail turns into a failed check.
  readelf -s "$elf" | grep -E '^ *[0-9]+: 20000000 .* _stack_end$' >/dev/null \
    || die "$elf: the stack does not end at the start of SRAM (is flip-link the linker?)"
done
export JOINT_FW_QEMU_ELF="$root/joint-fw/stm32f405/target/qemu/thumbv7em-none-eabihf/release/joint-fw"
[ -f "$JOINT_FW_QEMU_ELF" ] || die "the QEMU firmware ELF was not built: $JOINT_FW_QEMU_ELF"

step "legacy PIC18F1220 firmware (gpasm, links 1-6) and the gpsim bridge"
eval "$(legacy-pic-asm/build.sh --print-env)"

# --- the workspace's tests ---------------------------------------------------------------
step "clippy (benches and tests included)"
cargo clippy --workspace --all-targets -- -D warnings

# One cargo invocation for every crate, the system tests included: a separate
# `cargo test -p system-tests` would resolve other dependency features and rebuild most of the
# workspace (3 minutes on two cores). Cargo runs the test binaries one after another; the
# system tests (six QEMU boards, six gpsim PIC boards, paced to real time) also take turns
# inside their binaries (`system_tests::one_at_a_time`), so their timing is not starved.
step "cargo test: unit, property, integration and system tests of every crate"
cargo test --workspace --no-fail-fast

echo
echo "all tests passed in ${SECONDS}s"
