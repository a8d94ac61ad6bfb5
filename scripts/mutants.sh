#!/usr/bin/env bash
# Bounded mutation testing of the safety state machine (SPEC §8.1) for CI: cargo-mutants over
# safety/src/{lib,counter,position}.rs with the safety crate's tests (.cargo/mutants.toml),
# release profile. Runs one deterministic shard of the mutants, so every mutant is covered
# over MUTANTS_SHARDS consecutive CI runs on a rotating shard, and fails if any mutant in
# the shard is missed (cargo-mutants exits 2) or times out (3).
#
#   MUTANTS_SHARDS  number of shards (default 16: ~11 mutants, about 3 minutes on 2 cores)
#   MUTANTS_SHARD   which one, 0-based (default: the day of the year modulo MUTANTS_SHARDS)
#   MUTANTS_ALL=1   run every mutant instead (about an hour on 2 cores)
#
# The build directory is kept in target/mutants-build so dependencies are built once.
set -euo pipefail
cd "$(dirname "$0")/.."

version=27.1.0
if ! cargo mutants --version 2>/dev/null | grep -q "$version"; then
  echo "== installing cargo-mutants $version"
  cargo install --locked cargo-mutants --version "$version"
fi

shards=${MUTANTS_SHARDS:-16}
shard=${MUTANTS_SHARD:-$(( 10#$(date -u +%j) % shards ))}
args=(-p safety -o target/mutants-ci)
if [ "${MUTANTS_ALL:-0}" != 1 ]; then
  args+=(--shard "$shard/$shards" --sharding round-robin)
  echo "== mutation testing: shard $shard of $shards (round-robin; MUTANTS_SHARD to pick another)"
else
  echo "== mutation testing: every mutant"
fi
mkdir -p target/mutants-ci
export CARGO_TARGET_DIR="$PWD/target/mutants-build"
start=$(date +%s)
status=0
cargo mutants "${args[@]}" || status=$?
echo "== mutation testing took $(( $(date +%s) - start )) s"
if [ "$status" -ne 0 ]; then
  echo "cargo mutants failed (exit $status): missed or timed-out mutants:" >&2
  cat target/mutants-ci/mutants.out/missed.txt target/mutants-ci/mutants.out/timeout.txt 2>/dev/null >&2 || true
  exit "$status"
fi
