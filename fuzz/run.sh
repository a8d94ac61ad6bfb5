#!/usr/bin/env bash
# Fuzzes the log reader for a bounded time: `fuzz/run.sh SECONDS` (default 60).
#
# With a nightly toolchain: installs cargo-fuzz if missing and runs the libFuzzer target
# `log_reader` (fuzz/fuzz_targets/log_reader.rs) for SECONDS, its corpus seeded with the
# golden logs. Without nightly (e.g. a machine with only the pinned stable toolchain): runs
# the deterministic stable harness replay/tests/fuzz_reader.rs for up to SECONDS instead.
# Exits non-zero when an input makes the reader or replay panic.
set -euo pipefail
secs="${1:-60}"
here="$(cd "$(dirname "$0")" && pwd)"
root="$(dirname "$here")"

if cargo +nightly --version >/dev/null 2>&1; then
    if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
        echo "fuzz/run.sh: installing cargo-fuzz"
        cargo install cargo-fuzz --locked
    fi
    corpus="$here/corpus/log_reader"
    mkdir -p "$corpus"
    cp -n "$root"/logs/*.mcap "$corpus"/ 2>/dev/null || true
    cd "$here"
    exec cargo +nightly fuzz run log_reader "$corpus" -- \
        -max_total_time="$secs" -max_len=4000000 -rss_limit_mb=4096
else
    echo "fuzz/run.sh: no nightly toolchain; running the stable harness replay/tests/fuzz_reader.rs for up to ${secs} s"
    cd "$root"
    FUZZ_SECONDS="$secs" FUZZ_ITERATIONS="${FUZZ_ITERATIONS:-1000000}" \
        exec cargo test --release -p replay --test fuzz_reader -- --nocapture
fi
