#!/usr/bin/env bash
# Regenerates every golden log in logs/ and the expectations in logs/manifest.toml, from the
# CLI only, so that the set is reproducible: `logs/make_golden.sh`.
#
# The set (both poses; Settings A, B, C; noise, bias and integrated-gyro position as on the
# real machine; several set-points in both directions; the saturated-velocity variant; a
# trial with operator enable, an injected fault and re-enable):
#
#   extended-{A,B,C}-td300   the paper's settings, extended pose (B is SPEC §6's check value)
#   flexed-A-td300, flexed-B-td150, flexed-C-td450
#   extended-B-realism       gyro noise, bias, 1e-6 rad/s quantisation, integrated position
#   flexed-B-multi           60°, -30°, 15° set-points, 24 s
#   extended-B-satvel        smc-satvel@1 (v_max = 0.5 rad/s)
#   extended-B-fault         recorder-style: no /plant/state, u = 0 until enable, a latched
#                            gyro CRC fault and re-enable, realism as above
#
# Until `excavlog record` can record trials against `excavlog machine`, the logs are made by
# `excavlog sim` and, for the recorder-style one, by replay/examples/recorder_style.rs.
# The manifest skeleton below (descriptions, tolerances) is the source of truth: this script
# overwrites logs/manifest.toml, then `excavlog replay ci logs --bless` fills in the
# expectations and prints them.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --release --bin excavlog
cargo build --release -p replay --example recorder_style
target="${CARGO_TARGET_DIR:-target}"
x="$target/release/excavlog"
gen="$target/release/examples/recorder_style"

rm -f logs/*.mcap logs/*.mcap.partial
$x sim --pose extended --setting A --td-hat 0.3 --out logs/extended-A-td300.mcap
$x sim --pose extended --setting B --td-hat 0.3 --out logs/extended-B-td300.mcap
$x sim --pose extended --setting C --td-hat 0.3 --out logs/extended-C-td300.mcap
$x sim --pose flexed --setting A --td-hat 0.3 --out logs/flexed-A-td300.mcap
$x sim --pose flexed --setting B --td-hat 0.15 --out logs/flexed-B-td150.mcap
$x sim --pose flexed --setting C --td-hat 0.45 --out logs/flexed-C-td450.mcap
$x sim --config logs/scenarios/extended-B-realism.toml --out logs/extended-B-realism.mcap
$x sim --config logs/scenarios/flexed-B-multi.toml --out logs/flexed-B-multi.mcap
$x sim --pose extended --setting B --td-hat 0.3 --controller smc-satvel@1,v_max=0.5 \
    --out logs/extended-B-satvel.mcap
$gen --config logs/scenarios/extended-B-fault.toml --enable-tick 20 --fault-tick 400 \
    --reenable-tick 500 --out logs/extended-B-fault.mcap

cat > logs/manifest.toml <<'TOML'
version = 1

# A score regresses when worse than expected by more than max(abs, rel*|expected|).
[tolerance]
rel = 0.01
abs = 1e-9

[tolerance.keys.t_reach]
abs = 0.02

[tolerance.keys.settle_time]
abs = 0.02

[tolerance.keys.u_sign_changes]
rel = 0.1
abs = 2.0

[[log]]
file = "extended-A-td300.mcap"
description = "extended pose, Setting A (M_c = M_p = J_cab), Td_hat = 0.3 s, 90°, 12 s"

[[log]]
file = "extended-B-td300.mcap"
description = "the reference: extended pose, Setting B, Td_hat = 0.3 s, 90°, 12 s (SPEC §6 check value)"

[[log]]
file = "extended-C-td300.mcap"
description = "extended pose, Setting C (M_c = M_p = J_up), Td_hat = 0.3 s, 90°, 12 s"

[[log]]
file = "flexed-A-td300.mcap"
description = "flexed pose, Setting A, Td_hat = 0.3 s, 90°, 12 s"

[[log]]
file = "flexed-B-td150.mcap"
description = "flexed pose, Setting B, Td_hat = 0.15 s (half the plant's deadtime), 90°, 12 s"

[[log]]
file = "flexed-C-td450.mcap"
description = "flexed pose, Setting C, Td_hat = 0.45 s (over-predicting), 90°, 12 s"

[[log]]
file = "extended-B-realism.mcap"
description = "reference scenario with gyro noise 2e-3 rad/s, bias 5e-4 rad/s, 1e-6 rad/s quantisation, position integrated from the gyro"

[[log]]
file = "flexed-B-multi.mcap"
description = "flexed pose, Setting B: set-points 60°, -30°, 15° (both directions), 24 s"

[[log]]
file = "extended-B-satvel.mcap"
description = "smc-satvel@1 (surface velocity saturated at 0.5 rad/s), extended pose, Setting B, 12 s"

[[log]]
file = "extended-B-fault.mcap"
description = "recorder-style: no plant truth, u = 0 until operator enable (tick 20), gyro CRC fault at tick 400 latched until re-enable at tick 500, realistic gyro"
TOML

$x replay ci logs --bless
du -ch logs/*.mcap | tail -1
