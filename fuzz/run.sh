#!/usr/bin/env bash
# Fuzzes the readers of outside input for a bounded time: `fuzz/run.sh [SECONDS]`, or
# FUZZ_SECONDS (default 60), split evenly across the targets:
#
#   log_reader      an excavlog log (MCAP), read and replayed  (fuzz_targets/log_reader.rs)
#   dbc_loader      a DBC file, loaded strictly and leniently, then used
#   candump_reader  a candump -L file, read and written back
#
# Every target is seeded with SMALL inputs (fuzz/seeds/: short DBCs and candump files; for
# the log reader a golden log cut to its first chunks and recovered into a valid log, not
# the 30 MB golden logs) and its input length is capped, so each runs at well over
# 1 000 inputs/s; the number of inputs each tried, and the rate, are printed.
#
# With a nightly toolchain: installs cargo-fuzz if missing and runs the libFuzzer targets.
# Without nightly (a machine with only the pinned stable toolchain): runs the
# deterministic stable harness replay/tests/fuzz_reader.rs for the log reader instead.
# Exits non-zero when an input makes a target panic.
set -euo pipefail
secs="${1:-${FUZZ_SECONDS:-60}}"
here="$(cd "$(dirname "$0")" && pwd)"
root="$(dirname "$here")"
targets=(log_reader dbc_loader candump_reader)
per=$(( secs / ${#targets[@]} ))
[ "$per" -ge 1 ] || per=1

if ! cargo +nightly --version >/dev/null 2>&1; then
    echo "fuzz/run.sh: no nightly toolchain; running the stable harness replay/tests/fuzz_reader.rs for up to ${secs} s"
    cd "$root"
    FUZZ_SECONDS="$secs" FUZZ_ITERATIONS="${FUZZ_ITERATIONS:-1000000}" \
        exec cargo test --release -p replay --test fuzz_reader -- --nocapture
fi
if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
    echo "fuzz/run.sh: installing cargo-fuzz"
    cargo install cargo-fuzz --locked
fi

# Seeds for the log reader: the first 40 KiB of two golden logs, recovered into valid
# logs of a few chunks each.
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
mkdir -p "$here/corpus/log_reader" "$here/corpus/dbc_loader" "$here/corpus/candump_reader"
(cd "$root" && cargo build --release --quiet --bin excavlog)
for g in flexed-A-td300 extended-B-fault; do
    head -c 40960 "$root/logs/$g.mcap" > "$work/$g.cut.mcap"
    "$root/target/release/excavlog" recover "$work/$g.cut.mcap" "$here/corpus/log_reader/$g.seed.mcap" >/dev/null
done
cp -n "$here"/seeds/dbc/* "$here/corpus/dbc_loader/"
cp -n "$here"/seeds/candump/* "$here/corpus/candump_reader/"

max_len() {
    case "$1" in
        log_reader) echo 65536 ;;
        dbc_loader) echo 2048 ;;
        candump_reader) echo 4096 ;;
    esac
}

cd "$here"
status=0
for t in "${targets[@]}"; do
    echo "fuzz/run.sh: $t for ${per} s (max_len $(max_len "$t"))"
    if ! cargo +nightly fuzz run "$t" "corpus/$t" -- \
        -max_total_time="$per" -max_len="$(max_len "$t")" -rss_limit_mb=2048 \
        -print_final_stats=1 2> "$work/$t.err"; then
        status=1
        tail -n 60 "$work/$t.err"
    fi
    runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$work/$t.err" | grep -o '[0-9]*$' || echo 0)
    echo "fuzz/run.sh: $t: ${runs:-0} inputs in ${per} s ($(( ${runs:-0} / per )) inputs/s)"
done
exit "$status"
