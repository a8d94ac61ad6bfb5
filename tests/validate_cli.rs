//! `excavlog validate` (issue 12, item 4): the counterfactual's error measured on the
//! swing-compressible machine, calibrated against uncalibrated, with the JSON keys the
//! issue names.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

mod common;

use common::excavlog;

#[test]
fn the_calibrated_plant_predicts_the_machine_better_than_the_uncalibrated_one() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v");
    let o = excavlog()
        .args(["validate", "--quick", "--json", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let variants = v["variants"].as_array().unwrap();
    assert!(variants.len() >= 9, "{} runs", variants.len());
    assert_eq!(variants[0]["variant"], "baseline");
    for r in variants {
        for k in ["predicted", "predicted_uncalibrated", "actual"] {
            for key in ["sigma_rms", "t_reach", "t_sliding", "u_tv", "overshoot"] {
                assert!(r[k].get(key).is_some(), "{k}.{key} missing in {r}");
            }
        }
    }
    // Every variant's actual run is a log on the machine, next to the calibrated plant.
    for i in 1..variants.len() {
        let log = schema::Log::open(&out.join(format!("actual-{i:02}.mcap"))).unwrap();
        let machine: serde_json::Value =
            serde_json::from_str(&log.metadata()[schema::keys::MACHINE]).unwrap();
        assert_eq!(machine["model"], "swing-compressible");
    }
    assert!(out.join("plant.toml").is_file() && out.join("baseline.mcap").is_file());
    let f = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"));
    let (cal, uncal) = (
        f("median_sigma_rms_rel_error_calibrated"),
        f("median_sigma_rms_rel_error_uncalibrated"),
    );
    println!(
        "median sigma_rms error {cal} calibrated, {uncal} uncalibrated; Spearman {} / {}",
        f("spearman_calibrated"),
        f("spearman_uncalibrated")
    );
    // The runs compared are those the machine brings into the band; the others are
    // listed with what each plant predicted, not ranked as ties.
    let compared = v["runs_compared"].as_u64().unwrap() as usize;
    let excluded = v["excluded"].as_array().unwrap();
    assert_eq!(compared + excluded.len(), variants.len());
    for x in excluded {
        let x = x.as_str().unwrap();
        assert!(
            variants
                .iter()
                .any(|r| x.starts_with(r["variant"].as_str().unwrap())),
            "{x}"
        );
    }
    assert!(compared >= 8, "{compared} runs compared");
    // Measured here (quick, extended): 15 % against 44 %, Spearman 0.95 against 0.82 over
    // 9 of 10 runs (the machine never brings `Td_hat = 0.6` into the band in 8 s).
    assert!(cal < 0.5 * uncal, "calibrated {cal}, uncalibrated {uncal}");
    assert!(cal < 0.25, "calibrated median error {cal}");
    assert!(f("spearman_calibrated") >= 0.9);
    assert!(f("spearman_calibrated") > f("spearman_uncalibrated"));
}

#[test]
fn a_custom_pose_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let o = excavlog()
        .args(["validate", "--pose", "custom", "--out"])
        .arg(dir.path().join("v"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--pose"));
}

/// A failed run leaves nothing that looks like a log (the `.partial` of a log whose name
/// is taken by a directory is removed).
#[test]
fn a_failed_validation_leaves_no_partial_log() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v");
    std::fs::create_dir_all(out.join("actual-03.mcap")).unwrap();
    let o = excavlog()
        .args(["validate", "--quick", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let partial: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().ends_with(".partial"))
        .collect();
    assert!(partial.is_empty(), "{partial:?}");
}
