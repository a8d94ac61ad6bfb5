//! The golden logs' calibrated plants (`logs/*.plant.toml`, issue 12 item 6) are what
//! `excavlog calibrate` gives today: each is fitted again from the logs and parameters its
//! provenance names and must come out the same, so a change to the fit shows here (and
//! `replay ci` replays the trials on these files, guarding what they predict).

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::Path;
use std::process::Command;

#[test]
fn every_golden_plant_file_is_what_calibrate_gives() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<_> = std::fs::read_dir(root.join("logs"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with(".plant.toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 2, "{files:?}");
    let dir = tempfile::tempdir().unwrap();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let t: toml::Table = toml::from_str(&text).unwrap();
        let cal = &t["calibration"];
        let logs: Vec<String> = cal["logs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l["file"].as_str().unwrap().to_string())
            .collect();
        let params: Vec<&str> = cal["params"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["name"].as_str().unwrap())
            .collect();
        let model = t["plant"]["name"].as_str().unwrap();
        let out = dir.path().join(f.file_name().unwrap());
        let o = Command::new(env!("CARGO_BIN_EXE_excavlog"))
            .current_dir(root)
            .arg("calibrate")
            .args(&logs)
            .args(["--model", model, "--params", &params.join(","), "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let again = std::fs::read_to_string(&out).unwrap();
        assert_eq!(
            again,
            text,
            "{} is not what `excavlog calibrate {} --params {}` gives today (logs/make_golden.sh regenerates it)",
            f.display(),
            logs.join(" "),
            params.join(",")
        );
    }
}
