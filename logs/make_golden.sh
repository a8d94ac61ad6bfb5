#!/usr/bin/env bash
# Regenerates every golden log in logs/ and the expectations in logs/manifest.toml, from the
# CLI only, so that the set is reproducible: `logs/make_golden.sh`.
#
# The golden trials are recorded by `excavlog record` against the simulated machine, in
# virtual time (`--bus sim --fast`: deterministic), from the trial configs in
# logs/trials/: both poses; Settings A, B, C; gyro noise and bias with the position
# integrated from the gyro as on the real machine (the recorder always integrates it);
# several set-points in both directions; the saturated-velocity variant; an injected,
# latched gyro fault with operator release and re-enable; and two trials on the
# swing-compressible machine (both poses) with their calibrated plant files. Every trial starts with the
# operator enabling at 0.5 s (u = 0 and the set-point held before). One log of
# `excavlog sim` completes the set: it has the plant's truth, and its closed-loop baseline
# must reproduce it bit for bit.
#
# The manifest skeleton below (descriptions, tolerances) is the source of truth: this script
# overwrites logs/manifest.toml, then `excavlog replay ci logs --bless` fills in the
# expectations and prints them.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --release --bin excavlog
target="${CARGO_TARGET_DIR:-target}"
x="$target/release/excavlog"

rm -f logs/*.mcap logs/*.mcap.partial
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
for cfg in logs/trials/*.toml; do
    name="$(basename "$cfg" .toml)"
    duration="$(sed -n 's/^duration = //p' "$cfg")"
    "$x" record --bus sim --fast --config "$cfg" --duration "$duration" --out "$tmp/$name"
    files=("$tmp/$name"/*.mcap)
    if [ "${#files[@]}" -ne 1 ]; then
        echo "make_golden.sh: $name: expected one log, got ${#files[@]}" >&2
        exit 1
    fi
    mv "${files[0]}" "logs/$name.mcap"
done
"$x" sim --pose extended --setting B --td-hat 0.3 --out logs/sim-extended-B-td300.mcap
# The trials on swing-compressible (the machine that is not the model) get their calibrated
# plant, which the manifest names: the gate replays them on it.
for pose in extended flexed; do
    "$x" calibrate "logs/compressible-$pose.mcap" --params td,bias,j_up,k_s,d_s \
        --out "logs/compressible-$pose.plant.toml"
done

cat > logs/manifest.toml <<'TOML'
version = 2

# A score regresses when worse than expected by more than max(abs, rel*|expected|).
[tolerance]
rel = 0.01
abs = 1e-9

[tolerance.keys.t_reach]
abs = 0.02

[tolerance.keys.t_sliding]
abs = 0.02

[tolerance.keys.settle_time]
abs = 0.02

[tolerance.keys.u_sign_changes]
rel = 0.1
abs = 2.0

[[log]]
file = "extended-A-td300.mcap"
description = "recorded: Extended pose, Setting A (M_c = M_p = J_cab), Td_hat = 0.3 s, 90 degrees."

[[log]]
file = "extended-B-td300.mcap"
description = "recorded: The reference: extended pose, Setting B, Td_hat = 0.3 s, 90 degrees (SPEC 6 check value)."

[[log]]
file = "extended-C-td300.mcap"
description = "recorded: Extended pose, Setting C (M_c = M_p = J_up), Td_hat = 0.3 s, 90 degrees."

[[log]]
file = "flexed-A-td300.mcap"
description = "recorded: Flexed pose, Setting A, Td_hat = 0.3 s, 90 degrees."

[[log]]
file = "flexed-B-td150.mcap"
description = "recorded: Flexed pose, Setting B, Td_hat = 0.15 s (half the plant's deadtime), 90 degrees."

[[log]]
file = "flexed-C-td450.mcap"
description = "recorded: Flexed pose, Setting C, Td_hat = 0.45 s (over-predicting), 90 degrees."

[[log]]
file = "extended-B-realism.mcap"
description = "recorded: Reference scenario with gyro white noise 2e-3 rad/s and bias 5e-4 rad/s (the recorder integrates the gyro for the position, so the bias drifts it)."

[[log]]
file = "flexed-B-multi.mcap"
description = "recorded: Several set-points in both directions: 60, then -30, then 15 degrees, 24 s."

[[log]]
file = "extended-B-satvel.mcap"
description = "recorded: The saturated-velocity surface smc-satvel@1 (v_max = 0.5 rad/s), extended pose, Setting B."

[[log]]
file = "extended-B-fault.mcap"
description = "recorded: A gyro frame with a bad CRC at 4 s (u = 0 on that tick, latched), the operator releases and re-enables at 5 s; realistic gyro."

[[log]]
file = "sim-extended-B-td300.mcap"
description = "excavlog sim of the reference scenario (plant truth in /plant/state): its closed-loop baseline must reproduce it bit for bit, fidelity exactly 0"

[[log]]
file = "compressible-extended.mcap"
description = "recorded on swing-compressible (not the model): extended pose, Setting B, Td_hat = 0.3 s, 90 degrees; closed loop on its calibrated plant (excavlog calibrate, td,bias,j_up,k_s,d_s)."
plant = "compressible-extended.plant.toml"

[[log]]
file = "compressible-flexed.mcap"
description = "recorded on swing-compressible (not the model): flexed pose, Setting B, Td_hat = 0.3 s, 90 degrees; closed loop on its calibrated plant."
plant = "compressible-flexed.plant.toml"
TOML

"$x" replay ci logs --bless
du -ch logs/*.mcap | tail -1
