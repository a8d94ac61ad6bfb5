//! `excavlog calibrate` and the plant files replay runs on (issue 12, item 3): the fit on
//! a machine that is not the model (`swing-compressible`) lowers the residual and the
//! counterfactual's prediction error against what that machine really does; replay sim,
//! sweep and the CI gate run on the file and say so; bad input is refused, naming it.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

mod common;

use common::{excavlog, fails, json, ok, sim};

use std::path::Path;
use std::process::Command;

/// Own-window `sigma_rms` of each run of `replay sim --json` (`baseline` and each
/// variant's label).
fn predicted(
    log: &Path,
    plant: Option<&Path>,
    variants: &[&str],
    out: &Path,
) -> Vec<(String, f64)> {
    let mut c = excavlog();
    c.args(["replay", "sim"])
        .arg(log)
        .arg("--json")
        .arg("--out")
        .arg(out);
    if let Some(p) = plant {
        c.arg("--plant").arg(p);
    }
    for v in variants {
        c.args(["--controller", v]);
    }
    json(c.output().unwrap())
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["window"] == "own" && r["run"] != "recorded")
        .map(|r| {
            let name = match &r["run"] {
                serde_json::Value::String(s) => s.clone(),
                o => o["label"].as_str().unwrap().to_string(),
            };
            (name, r["sigma_rms"].as_f64().unwrap())
        })
        .collect()
}

fn sigma_rms(log: &Path) -> f64 {
    let v = json(
        excavlog()
            .arg("score")
            .arg(log)
            .arg("--json")
            .output()
            .unwrap(),
    );
    v.as_array().unwrap().last().unwrap()["sigma_rms"]
        .as_f64()
        .unwrap()
}

fn median(mut x: Vec<f64>) -> f64 {
    x.sort_by(f64::total_cmp);
    x[x.len() / 2]
}

/// The seeded baseline trial on `swing-compressible` (extended pose, Setting B,
/// `Td_hat = 0.3`), calibrated with `td,bias,j_up,k_s,d_s`: the calibrated plant predicts
/// the machine's `sigma_rms` under three other look-aheads better than the uncalibrated
/// `paper-swing` (median relative error), and its fidelity on the log is better.
#[test]
fn calibration_reduces_the_prediction_error_on_a_machine_that_is_not_the_model() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = sim(d, "base", &["--machine", "swing-compressible"]);
    let plant = d.join("plant.toml");
    let cal = json(
        excavlog()
            .arg("calibrate")
            .arg(&base)
            .args(["--params", "td,bias,j_up,k_s,d_s", "--json", "--out"])
            .arg(&plant)
            .output()
            .unwrap(),
    );
    let fit = &cal["fit"];
    assert!(
        fit["rms_after"].as_f64().unwrap() < 0.9 * fit["rms_before"].as_f64().unwrap(),
        "{fit}"
    );
    // The file is whole and says where it came from.
    let text = std::fs::read_to_string(&plant).unwrap();
    let file: toml::Table = toml::from_str(&text).unwrap();
    assert_eq!(file["plant"]["name"].as_str(), Some("paper-swing"));
    let logs = file["calibration"]["logs"].as_array().unwrap();
    assert_eq!(logs.len(), 1);
    assert!(logs[0]["file"].as_str().unwrap().ends_with("base.mcap"));
    assert!(!std::fs::exists(schema::partial_path(&plant)).unwrap());

    let variants = ["smc@1,td_hat=0.2", "smc@1,td_hat=0.4", "smc@1,td_hat=0.5"];
    let mut actual = vec![("baseline".to_string(), sigma_rms(&base))];
    for (v, td) in variants.iter().zip(["0.2", "0.4", "0.5"]) {
        let log = sim(
            d,
            &format!("actual{td}"),
            &["--machine", "swing-compressible", "--td-hat", td],
        );
        actual.push((v.to_string(), sigma_rms(&log)));
    }
    let rel = |pred: &[(String, f64)]| -> Vec<f64> {
        actual
            .iter()
            .map(|(name, a)| {
                let p = pred.iter().find(|(n, _)| n == name).unwrap().1;
                (p - a).abs() / a
            })
            .collect()
    };
    let uncal = predicted(&base, None, &variants, &d.join("r0"));
    let calp = predicted(&base, Some(&plant), &variants, &d.join("r1"));
    let (e_uncal, e_cal) = (rel(&uncal), rel(&calp));
    println!("actual {actual:?}\nuncalibrated {uncal:?} errors {e_uncal:?}\ncalibrated {calp:?} errors {e_cal:?}");
    assert!(
        median(e_cal.clone()) < 0.5 * median(e_uncal.clone()),
        "median relative sigma_rms error: calibrated {e_cal:?}, uncalibrated {e_uncal:?}"
    );

    // The fidelity on the log, and the replayed logs name the plant file.
    let fid = |plant: Option<&Path>, out: &str| {
        let mut c = excavlog();
        c.args(["replay", "sim"])
            .arg(&base)
            .arg("--json")
            .arg("--out")
            .arg(d.join(out));
        if let Some(p) = plant {
            c.arg("--plant").arg(p);
        }
        let v = json(c.output().unwrap());
        let row = v.as_array().unwrap()[0].clone();
        (
            row["plant_fidelity"]["vel_rms"].as_f64().unwrap(),
            row["plant"].as_str().unwrap().to_string(),
        )
    };
    let (f0, p0) = fid(None, "f0");
    let (f1, p1) = fid(Some(&plant), "f1");
    assert!(
        f1 < 0.7 * f0,
        "velocity fidelity {f1} on the calibrated plant, {f0} on the log's"
    );
    assert!(p0.contains("the log's own"), "{p0}");
    assert!(
        p1.contains("plant.toml") && p1.contains("calibrated on 1 log"),
        "{p1}"
    );
    let replayed = schema::Log::open(&d.join("f1/baseline.mcap")).unwrap();
    let meta: serde_json::Value =
        serde_json::from_str(&replayed.metadata()[schema::keys::PLANT_CALIBRATION]).unwrap();
    assert!(meta["file"].as_str().unwrap().ends_with("plant.toml"));
    assert!(meta["calibration"]["logs"][0]["file"]
        .as_str()
        .unwrap()
        .ends_with("base.mcap"));
    let unreplayed = schema::Log::open(&d.join("f0/baseline.mcap")).unwrap();
    assert!(!unreplayed
        .metadata()
        .contains_key(schema::keys::PLANT_CALIBRATION));
    // The replayed plant is the file's, parameter for parameter.
    let plant_meta: serde_json::Value =
        serde_json::from_str(&replayed.metadata()[schema::keys::PLANT]).unwrap();
    let file_td = file["plant"]["params"]["td"].as_float().unwrap();
    assert_eq!(
        plant_meta["params"]["td"].as_f64().unwrap().to_bits(),
        file_td.to_bits()
    );

    // Sweep runs on it too and says so.
    let sw = json(
        excavlog()
            .args(["replay", "sweep"])
            .arg(&base)
            .args(["--grid", "td_hat=0.3,0.4", "--json", "--plant"])
            .arg(&plant)
            .output()
            .unwrap(),
    );
    assert!(sw
        .as_array()
        .unwrap()
        .iter()
        .all(|r| r["plant"].as_str().unwrap().contains("plant.toml")));
}

/// Two logs fitted together: every tick of both in the fit, both named in the file.
#[test]
fn several_logs_are_fitted_together() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let a = sim(d, "a", &["--machine", "swing-compressible"]);
    let b = sim(
        d,
        "b",
        &[
            "--machine",
            "swing-compressible",
            "--pd-deg",
            "45",
            "--seed",
            "7",
        ],
    );
    let one = json(
        excavlog()
            .arg("calibrate")
            .arg(&a)
            .arg("--json")
            .arg("--out")
            .arg(d.join("1.toml"))
            .output()
            .unwrap(),
    );
    let two = json(
        excavlog()
            .arg("calibrate")
            .args([&a, &b])
            .arg("--json")
            .arg("--out")
            .arg(d.join("2.toml"))
            .output()
            .unwrap(),
    );
    let n = |v: &serde_json::Value| v["fit"]["samples"].as_u64().unwrap();
    assert!(n(&two) > n(&one) + 1000, "{} vs {}", n(&two), n(&one));
    let logs = two["plant_file"]["calibration"]["logs"].as_array().unwrap();
    assert_eq!(logs.len(), 2);
    let text = std::fs::read_to_string(d.join("2.toml")).unwrap();
    assert!(text.contains("a.mcap") && text.contains("b.mcap"));
}

/// Bad input: a clear error naming what is wrong, and no plant file written.
#[test]
fn bad_input_is_refused_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = sim(d, "log", &[]);
    let out = d.join("p.toml");
    let run = |args: &[&str]| {
        let mut c = excavlog();
        c.arg("calibrate").args(args).arg("--out").arg(&out);
        c.output().unwrap()
    };
    let l = log.to_str().unwrap();
    for (args, want) in [
        (vec![l, "--params", "j_up"], "must include `td`"),
        (vec![l, "--params", "td,td"], "given twice"),
        (vec![l, "--params", "td,mass"], "mass"),
        (vec![l, "--max-delay", "0"], "--max-delay"),
        (vec![l, "--max-delay", "nan"], "--max-delay"),
        (vec!["missing.mcap"], "missing.mcap"),
    ] {
        let e = fails(run(&args));
        assert!(e.contains(want), "{args:?}: {e}");
        assert!(!out.exists(), "{args:?} wrote a plant file");
    }
    // Its own input as output.
    let e = fails(
        excavlog()
            .arg("calibrate")
            .arg(&log)
            .arg("--out")
            .arg(&log)
            .output()
            .unwrap(),
    );
    assert!(e.contains("own input"), "{e}");
    assert!(schema::Log::open(&log).is_ok());

    // A plant file that is not one: replay names the file and the key.
    ok(run(&[l]));
    let good = std::fs::read_to_string(&out).unwrap();
    for (text, want) in [
        (good.replace("td = ", "tdd = "), "tdd"),
        (
            good.replace("name = \"paper-swing\"", "name = \"excavator-9000\""),
            "excavator-9000",
        ),
        (good.replace("j_up = ", "j_up = -"), "j_up"),
        ("[plant\n".to_string(), "not a plant file"),
    ] {
        let bad = d.join("bad.toml");
        std::fs::write(&bad, &text).unwrap();
        let e = fails(
            excavlog()
                .args(["replay", "sim"])
                .arg(&log)
                .arg("--plant")
                .arg(&bad)
                .arg("--out")
                .arg(d.join("r"))
                .output()
                .unwrap(),
        );
        assert!(e.contains("bad.toml") && e.contains(want), "{e}");
    }
    let e = fails(
        excavlog()
            .args(["replay", "sim"])
            .arg(&log)
            .arg("--plant")
            .arg(d.join("none.toml"))
            .output()
            .unwrap(),
    );
    assert!(e.contains("none.toml"), "{e}");
}

/// A manifest's `plant` makes the gate run the closed loop on the calibrated plant: the
/// blessed expectations pass, and a changed plant file fails the gate.
#[test]
fn the_gate_guards_the_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = sim(d, "trial", &["--machine", "swing-compressible"]);
    ok(excavlog()
        .arg("calibrate")
        .arg(&log)
        .arg("--out")
        .arg(d.join("trial.plant.toml"))
        .output()
        .unwrap());
    std::fs::write(
        d.join("manifest.toml"),
        "version = 2\n\n[[log]]\nfile = \"trial.mcap\"\nplant = \"trial.plant.toml\"\n",
    )
    .unwrap();
    ok(excavlog()
        .args(["replay", "ci"])
        .arg(d)
        .arg("--bless")
        .output()
        .unwrap());
    let manifest = std::fs::read_to_string(d.join("manifest.toml")).unwrap();
    assert!(
        manifest.contains("plant = \"trial.plant.toml\""),
        "{manifest}"
    );
    let pass = excavlog().args(["replay", "ci"]).arg(d).output().unwrap();
    assert_eq!(
        pass.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&pass.stdout)
    );
    // The same gate on the log's own plant would differ: the expectations are the
    // calibrated plant's.
    let p = d.join("trial.plant.toml");
    let text = std::fs::read_to_string(&p).unwrap();
    let td_line = text
        .lines()
        .find(|l| l.starts_with("td = "))
        .unwrap()
        .to_string();
    let td: f64 = td_line[5..].parse().unwrap();
    std::fs::write(&p, text.replace(&td_line, &format!("td = {}", td + 0.05))).unwrap();
    let fail = excavlog().args(["replay", "ci"]).arg(d).output().unwrap();
    assert_eq!(
        fail.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&fail.stdout)
    );
    std::fs::write(&p, "[plant]\n").unwrap();
    let err = excavlog().args(["replay", "ci"]).arg(d).output().unwrap();
    let out =
        String::from_utf8_lossy(&err.stdout).into_owned() + &String::from_utf8_lossy(&err.stderr);
    assert_eq!(err.status.code(), Some(2), "{out}");
    assert!(out.contains("trial.plant.toml"), "{out}");
}

/// `report --replay` and `view --replay` show the recorded run and its replayed baseline
/// together (issue 12, item 5): on the calibrated plant when given, named with its
/// fidelity; the replayed logs are kept beside the output.
#[test]
fn report_and_view_overlay_the_replayed_baseline() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = sim(d, "trial", &["--machine", "swing-compressible"]);
    let plant = d.join("plant.toml");
    ok(excavlog()
        .arg("calibrate")
        .arg(&log)
        .arg("--out")
        .arg(&plant)
        .output()
        .unwrap());
    let rep = d.join("report");
    ok(excavlog()
        .arg("report")
        .arg(&log)
        .args(["--replay", "--plant"])
        .arg(&plant)
        .arg("--out")
        .arg(&rep)
        .output()
        .unwrap());
    let html = std::fs::read_to_string(rep.join("index.html")).unwrap();
    assert!(
        html.contains("Recorded and replayed baseline"),
        "no overlay section"
    );
    assert!(
        html.contains("from ") && html.contains("plant.toml"),
        "the plant is not named"
    );
    assert!(html.contains("velocity RMS"), "no fidelity");
    let png = std::fs::read(rep.join("run-trial-replayed.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let replayed = schema::Log::open(&rep.join("replay-trial/baseline.mcap")).unwrap();
    assert!(replayed
        .metadata()
        .contains_key(schema::keys::PLANT_CALIBRATION));
    // Without --plant: the log's own plant, and the report says so.
    let rep0 = d.join("report0");
    ok(excavlog()
        .arg("report")
        .arg(&log)
        .arg("--replay")
        .arg("--out")
        .arg(&rep0)
        .output()
        .unwrap());
    let html0 = std::fs::read_to_string(rep0.join("index.html")).unwrap();
    assert!(
        html0.contains("the log&#39;s own parameters"),
        "the plant is not named"
    );
    // Without --replay: no replay.
    let rep1 = d.join("report1");
    ok(excavlog()
        .arg("report")
        .arg(&log)
        .arg("--out")
        .arg(&rep1)
        .output()
        .unwrap());
    assert!(!std::fs::read_to_string(rep1.join("index.html"))
        .unwrap()
        .contains("replayed baseline"));
    assert!(!rep1.join("replay-trial").exists());
    // --plant needs --replay.
    let o = excavlog()
        .arg("report")
        .arg(&log)
        .arg("--plant")
        .arg(&plant)
        .arg("--out")
        .arg(&rep1)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));

    let rrd = d.join("v.rrd");
    let o = ok(excavlog()
        .arg("view")
        .arg(&log)
        .args(["--replay", "--plant"])
        .arg(&plant)
        .arg("--save")
        .arg(&rrd)
        .output()
        .unwrap());
    assert!(String::from_utf8_lossy(&o.stderr).contains("replayed baseline on paper-swing from"));
    assert!(std::fs::metadata(&rrd).unwrap().len() > 1000);
    assert!(d.join("v.rrd.replay/trial/baseline.mcap").is_file());
}

/// `calibrate --model swing-compressible`: the file names that model with its table, and
/// replay then runs it (fidelity on the log better than paper-swing's calibration), says
/// so, and writes it into the replayed logs' `plant`; a parameter the model being fitted
/// does not have is refused.
#[test]
fn swing_compressible_is_calibrated_and_replayed_where_identifiable() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = sim(d, "trial", &["--machine", "swing-compressible"]);
    let comp = d.join("comp.toml");
    let cal = json(
        excavlog()
            .arg("calibrate")
            .arg(&log)
            .args([
                "--model",
                "swing-compressible",
                "--params",
                "td,bias,j_up,bulk_modulus",
                "--json",
                "--out",
            ])
            .arg(&comp)
            .output()
            .unwrap(),
    );
    assert_eq!(cal["plant_file"]["plant"]["name"], "swing-compressible");
    let text = std::fs::read_to_string(&comp).unwrap();
    assert!(
        text.contains("[plant.compressible]") && text.contains("bulk_modulus = "),
        "{text}"
    );
    let paper = d.join("paper.toml");
    ok(excavlog()
        .arg("calibrate")
        .arg(&log)
        .args(["--params", "td,bias,j_up,k_s,d_s", "--out"])
        .arg(&paper)
        .output()
        .unwrap());
    let fid = |plant: &Path, out: &str| {
        let v = json(
            excavlog()
                .args(["replay", "sim"])
                .arg(&log)
                .arg("--json")
                .arg("--plant")
                .arg(plant)
                .arg("--out")
                .arg(d.join(out))
                .output()
                .unwrap(),
        );
        let row = v.as_array().unwrap()[0].clone();
        (
            row["plant_fidelity"]["vel_rms"].as_f64().unwrap(),
            row["plant"].as_str().unwrap().to_string(),
        )
    };
    let (fc, pc) = fid(&comp, "c");
    let (fp, _) = fid(&paper, "p");
    assert!(pc.starts_with("swing-compressible from"), "{pc}");
    assert!(
        fc < 0.5 * fp,
        "fidelity {fc} on swing-compressible, {fp} on calibrated paper-swing"
    );
    let replayed = schema::Log::open(&d.join("c/baseline.mcap")).unwrap();
    let plant: serde_json::Value =
        serde_json::from_str(&replayed.metadata()[schema::keys::PLANT]).unwrap();
    assert_eq!(plant["name"], "swing-compressible");
    assert!(plant["compressible"]["bulk_modulus"].as_f64().unwrap() > 1e8);
    // The replayed log replays again, on the same plant: its own baseline, bit for bit.
    let again = json(
        excavlog()
            .args(["replay", "sim"])
            .arg(d.join("c/baseline.mcap"))
            .arg("--json")
            .arg("--out")
            .arg(d.join("cc"))
            .output()
            .unwrap(),
    );
    assert_eq!(
        again[0]["plant_fidelity"]["vel_rms"].as_f64(),
        Some(0.0),
        "{}",
        again[0]
    );

    // bulk_modulus is swing-compressible's only.
    let o = excavlog()
        .arg("calibrate")
        .arg(&log)
        .args(["--params", "td,bulk_modulus", "--out"])
        .arg(d.join("x.toml"))
        .output()
        .unwrap();
    let e = fails(o);
    assert!(e.contains("swing-compressible only"), "{e}");
    assert!(!d.join("x.toml").exists());
    // A paper-swing log calibrated as swing-compressible starts from its defaults, and says so.
    let plain = sim(d, "plain", &[]);
    let o = ok(excavlog()
        .arg("calibrate")
        .arg(&plain)
        .args([
            "--model",
            "swing-compressible",
            "--params",
            "td,j_up",
            "--out",
        ])
        .arg(d.join("y.toml"))
        .output()
        .unwrap());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not recorded on swing-compressible"));
}

/// `replay ci --plant FILE` runs every log on the file (over its own plant and the
/// manifest's): expectations blessed on it pass on it and fail without it.
#[test]
fn the_gate_runs_on_a_plant_file_given_on_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = sim(d, "trial", &["--machine", "swing-compressible"]);
    let plant = d.join("plant.toml");
    ok(excavlog()
        .arg("calibrate")
        .arg(&log)
        .arg("--out")
        .arg(&plant)
        .output()
        .unwrap());
    let g = d.join("gate");
    std::fs::create_dir_all(&g).unwrap();
    std::fs::copy(&log, g.join("trial.mcap")).unwrap();
    std::fs::write(
        g.join("manifest.toml"),
        "version = 2\n\n[[log]]\nfile = \"trial.mcap\"\n",
    )
    .unwrap();
    ok(excavlog()
        .args(["replay", "ci"])
        .arg(&g)
        .arg("--bless")
        .arg("--plant")
        .arg(&plant)
        .output()
        .unwrap());
    let on = excavlog()
        .args(["replay", "ci"])
        .arg(&g)
        .arg("--plant")
        .arg(&plant)
        .output()
        .unwrap();
    assert_eq!(
        on.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&on.stdout)
    );
    let off = excavlog().args(["replay", "ci"]).arg(&g).output().unwrap();
    assert_eq!(
        off.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&off.stdout)
    );
    let bad = excavlog()
        .args(["replay", "ci"])
        .arg(&g)
        .arg("--plant")
        .arg(d.join("none.toml"))
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("none.toml"));
}

/// What an adversary found (each was a defect): outputs that are not regular files,
/// recordings whose first ticks have no gyro reading, a deadtime stopped at the searched
/// range, a report that could not replay, the gate hiding why a plant file is bad.
#[test]
fn adversarial_inputs_found_before() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = sim(d, "trial", &[]);
    // A symbolic link or a FIFO as the output is refused, not replaced by the rename.
    let link = d.join("link");
    std::os::unix::fs::symlink(d.join("target.toml"), &link).unwrap();
    let fifo = d.join("fifo");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    for out in [&link, &fifo] {
        let e = fails(
            excavlog()
                .arg("calibrate")
                .arg(&log)
                .arg("--out")
                .arg(out)
                .output()
                .unwrap(),
        );
        assert!(e.contains("regular file"), "{e}");
        let e = fails(
            excavlog()
                .args(["replay", "sweep"])
                .arg(&log)
                .args(["--grid", "td_hat=0.3", "--quiet", "--out"])
                .arg(out)
                .output()
                .unwrap(),
        );
        assert!(e.contains("regular file"), "{e}");
        let e = fails(
            excavlog()
                .arg("sim")
                .arg("--out")
                .arg(out)
                .output()
                .unwrap(),
        );
        assert!(e.contains("regular file"), "{e}");
    }
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    assert!(!d.join("target.toml").exists());
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());

    // A recording whose first ticks have no gyro reading (NaN) is fitted without them.
    let rec = d.join("rec");
    ok(excavlog()
        .args([
            "record",
            "--bus",
            "sim",
            "--fast",
            "--duration",
            "13",
            "--inject",
            "gyro-dropout@0:0.3",
            "--out",
        ])
        .arg(&rec)
        .output()
        .unwrap());
    let file = std::fs::read_dir(&rec)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .unwrap();
    let r = schema::Log::open(&file).unwrap();
    assert!(
        r.ticks().iter().any(|(_, t)| !t.v.is_finite()),
        "the injection left no NaN tick"
    );
    let cal = json(
        excavlog()
            .arg("calibrate")
            .arg(&file)
            .arg("--json")
            .arg("--out")
            .arg(d.join("rec.toml"))
            .output()
            .unwrap(),
    );
    let td = cal["fit"]["params"][0]["value"].as_f64().unwrap();
    assert!((td - 0.3).abs() < 0.01, "td {td}");
    ok(excavlog().arg("identify").arg(&file).output().unwrap());

    // A deadtime stopped at the end of the searched range says so.
    let o = ok(excavlog()
        .arg("calibrate")
        .arg(&log)
        .args(["--max-delay", "0.2", "--out"])
        .arg(d.join("short.toml"))
        .output()
        .unwrap());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("end of the searched range"), "{e}");

    // A report that cannot replay a run says so on stderr, not only in the page.
    let cd = d.join("trial.log");
    ok(excavlog()
        .arg("export-candump")
        .arg(&file)
        .arg(&cd)
        .output()
        .unwrap());
    let imported = d.join("imported.mcap");
    ok(excavlog()
        .arg("import-candump")
        .arg(&cd)
        .arg(&imported)
        .output()
        .unwrap());
    let o = ok(excavlog()
        .arg("report")
        .arg(&imported)
        .args(["--replay", "--out"])
        .arg(d.join("rep"))
        .output()
        .unwrap());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no replayed baseline"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    // The gate names the key and the reason of a bad plant file.
    let plant = d.join("p.toml");
    ok(excavlog()
        .arg("calibrate")
        .arg(&log)
        .arg("--out")
        .arg(&plant)
        .output()
        .unwrap());
    let g = d.join("gate");
    std::fs::create_dir_all(&g).unwrap();
    std::fs::copy(&log, g.join("trial.mcap")).unwrap();
    let text = std::fs::read_to_string(&plant).unwrap();
    let td_line = text.lines().find(|l| l.starts_with("td = ")).unwrap();
    std::fs::write(g.join("bad.toml"), text.replace(td_line, "td = nan")).unwrap();
    std::fs::write(
        g.join("manifest.toml"),
        "version = 2\n\n[[log]]\nfile = \"trial.mcap\"\nplant = \"bad.toml\"\n",
    )
    .unwrap();
    let o = excavlog().args(["replay", "ci"]).arg(&g).output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{out}");
    assert!(out.contains("bad.toml") && out.contains("`td`"), "{out}");
}
