//! The machine model is selectable wherever a machine is simulated (issue 12, item 1):
//! `excavlog sim --machine`, a trial config's `[machine]` for `record --bus sim`, and
//! replay says which plant it ran when the log's machine was another.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

/// `excavlog score --json` of one log: its last segment's row (the set-point step; a
/// recording starts with a hold), without the file name.
fn score(file: &Path) -> serde_json::Value {
    let o = ok(excavlog()
        .arg("score")
        .arg(file)
        .arg("--json")
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let mut row = v.as_array().unwrap().last().unwrap().clone();
    row.as_object_mut().unwrap().remove("file");
    row
}

/// The log's metadata `machine`, parsed.
fn machine_meta(file: &Path) -> Option<serde_json::Value> {
    let log = schema::Log::open(file).unwrap();
    log.metadata()
        .get(schema::keys::MACHINE)
        .map(|j| serde_json::from_str(j).unwrap())
}

fn sim(dir: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(format!("{name}.mcap"));
    ok(excavlog()
        .arg("sim")
        .args(extra)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap());
    out
}

#[test]
fn sim_runs_the_model_it_is_given_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let paper = sim(dir.path(), "paper", &[]);
    let comp = sim(dir.path(), "comp", &["--machine", "swing-compressible"]);
    let again = sim(dir.path(), "again", &["--machine", "swing-compressible"]);

    assert_eq!(machine_meta(&paper).unwrap()["model"], "paper-swing");
    let m = machine_meta(&comp).unwrap();
    assert_eq!(m["model"], "swing-compressible", "{m}");
    assert!(m["params"]["bulk_modulus"].as_f64().unwrap() > 1e8, "{m}");

    // A different machine: the compressible oil lets the state penetrate the surface
    // further (paper Section V); bit-for-bit the same on a second run.
    let (sp, sc) = (score(&paper), score(&comp));
    let pen = |s: &serde_json::Value| s["penetration"].as_f64().unwrap();
    assert!(pen(&sc) > 1.5 * pen(&sp), "{sp} vs {sc}");
    assert_eq!(sc, score(&again));

    // Replay runs its own plant, and says the log's machine was another.
    let o = ok(excavlog()
        .args(["replay", "sim"])
        .arg(&comp)
        .arg("--out")
        .arg(dir.path().join("replay"))
        .output()
        .unwrap());
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(text.contains("on the built-in plant paper-swing"), "{text}");
    assert!(
        text.contains("recorded on the simulated machine `swing-compressible`"),
        "{text}"
    );
    let o = ok(excavlog()
        .args(["replay", "sim"])
        .arg(&paper)
        .arg("--out")
        .arg(dir.path().join("replay2"))
        .output()
        .unwrap());
    assert!(!String::from_utf8_lossy(&o.stdout).contains("simulated machine `"));

    let o = excavlog()
        .args(["sim", "--machine", "steam-engine", "--out"])
        .arg(dir.path().join("x.mcap"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("steam-engine") && err.contains("swing-compressible"),
        "{err}"
    );
    assert!(!dir.path().join("x.mcap").exists());
}

#[test]
fn a_trial_config_picks_the_simulated_machine() {
    let dir = tempfile::tempdir().unwrap();
    let record = |name: &str, toml: &str| -> Output {
        let cfg = dir.path().join(format!("{name}.toml"));
        std::fs::write(&cfg, format!("trial_id = \"{name}\"\n{toml}")).unwrap();
        excavlog()
            .args([
                "record",
                "--bus",
                "sim",
                "--fast",
                "--duration",
                "6",
                "--config",
            ])
            .arg(&cfg)
            .arg("--out")
            .arg(dir.path().join(name))
            .output()
            .unwrap()
    };
    ok(record("paper", ""));
    ok(record(
        "comp",
        "[machine]\nmodel = \"swing-compressible\"\ninertia = \"experiment\"\n",
    ));
    let paper = dir.path().join("paper/paper-000.mcap");
    let comp = dir.path().join("comp/comp-000.mcap");
    assert_eq!(machine_meta(&paper).unwrap()["model"], "paper-swing");
    let m = machine_meta(&comp).unwrap();
    assert_eq!(m["model"], "swing-compressible");
    // The experiment's inertia ratio (paper Section V-A), in the extended pose.
    let ratio = m["params"]["j_up"].as_f64().unwrap() / m["params"]["j_cab"].as_f64().unwrap();
    assert!((ratio - 9.92).abs() < 1e-9, "{m}");
    let pen = |f: &Path| score(f)["penetration"].as_f64().unwrap();
    assert!(
        pen(&comp) > 1.5 * pen(&paper),
        "{} vs {}",
        pen(&comp),
        pen(&paper)
    );

    // The machine is the trial's `[machine]`, never a second one under `[model]`.
    let o = record(
        "nested",
        "[model.machine]\nmodel = \"swing-compressible\"\n",
    );
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("[model.machine]") && err.contains("nested.toml"),
        "{err}"
    );
    assert!(
        !dir.path().join("nested").exists()
            || std::fs::read_dir(dir.path().join("nested"))
                .unwrap()
                .count()
                == 0
    );
    let o = record(
        "badparam",
        "[machine]\nmodel = \"swing-compressible\"\n[machine.compressible]\nbulk_modulus = -1.0\n",
    );
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bulk_modulus"), "{err}");
}

/// The adversary's cases: what the model cannot integrate, a step that does not divide the
/// period, machine settings that would be ignored, and a study that would ignore the
/// machine are all refused, naming what is wrong, and leave no log.
#[test]
fn machine_settings_that_cannot_mean_what_they_say_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = |name: &str, toml: &str, extra: &[&str]| -> Output {
        let cfg = d.join(format!("{name}.toml"));
        std::fs::write(&cfg, format!("name = \"{name}\"\n{toml}")).unwrap();
        excavlog()
            .arg("sim")
            .arg("--config")
            .arg(&cfg)
            .args(extra)
            .arg("--out")
            .arg(d.join(format!("{name}.mcap")))
            .output()
            .unwrap()
    };
    for (name, toml, says) in [
        (
            "nan",
            "[machine]\nmodel = \"swing-compressible\"\n[machine.compressible.actuator]\ngear_ratio = 1e50\n",
            "not finite from t = ",
        ),
        ("step", "period = 0.0015\n[plant]\nstep = 1e-3\n", "must divide `period`"),
        (
            "cstep",
            "period = 0.0015\n[machine]\nmodel = \"swing-compressible\"\n[machine.compressible]\nstep = 7e-4\n",
            "[machine.compressible] `step`",
        ),
        (
            "ignored",
            "[machine]\ninertia = \"experiment\"\n[machine.compressible]\nbulk_modulus = 1e3\n",
            "apply to model = \"swing-compressible\" only",
        ),
        (
            "inf",
            "[machine]\nmodel = \"swing-compressible\"\n[machine.compressible]\nj_cab = inf\n",
            "j_cab",
        ),
    ] {
        let o = run(name, toml, &[]);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{name}: {e}");
        assert!(e.contains(says), "{name}: {e}");
        assert!(!d.join(format!("{name}.mcap")).exists(), "{name}");
    }

    // A study runs on the machine it is given, or refuses.
    let o = run(
        "rob",
        "",
        &[
            "--machine",
            "swing-compressible",
            "--study",
            "robustness",
            "--trials",
            "1",
        ],
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("paper-swing only"), "{e}");
    let out = d.join("settings");
    let o = excavlog()
        .args([
            "sim",
            "--machine",
            "swing-compressible",
            "--study",
            "settings",
            "--duration",
            "2",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let logs: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert!(logs.len() >= 6, "{logs:?}");
    for l in &logs {
        assert_eq!(
            machine_meta(l).unwrap()["model"],
            "swing-compressible",
            "{}",
            l.display()
        );
    }

    // `replay check` is open loop: no word about the closed-loop plant.
    let comp = sim(d, "comp", &["--machine", "swing-compressible"]);
    let o = excavlog()
        .args(["replay", "check"])
        .arg(&comp)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{text}");
    assert!(!text.contains("closed-loop replay runs"), "{text}");
}

/// The deadtime, gyro and torque flags set the machine that runs: `[plant]` always (what
/// replay models), `swing-compressible`'s own when that is the machine; a paper-swing run
/// with them is not refused as "compressible settings given" (it was, once).
#[test]
fn the_machine_flags_set_the_machine_that_runs() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let paper = sim(d, "paper", &["--plant-td", "0.31"]);
    assert_eq!(machine_meta(&paper).unwrap()["model"], "paper-swing");
    let comp = sim(
        d,
        "comp",
        &["--machine", "swing-compressible", "--plant-td", "0.35"],
    );
    assert_eq!(machine_meta(&comp).unwrap()["params"]["td"], 0.35);
    for machine in ["paper-swing", "swing-compressible"] {
        let o = excavlog()
            .args([
                "machine",
                "--machine",
                machine,
                "--plant-td",
                "0.31",
                "--gyro-noise",
                "1e-3",
            ])
            .args([
                "--gyro-bias",
                "1e-4",
                "--external-torque",
                "10",
                "--listen",
                "127.0.0.1:0",
            ])
            .args(["--duration", "0.3"])
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{machine}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

/// The reviewer's cases: the step is checked against the period the plant is advanced by
/// (the controller's, after the spec's overrides), not the scenario's; a trial config's
/// `[model] period` (which only times its set-points) is not held to it; `--machine
/// paper-swing` overrides a compressible config; `[machine]` errors say `[machine]`.
#[test]
fn the_step_is_checked_against_the_controllers_period() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = excavlog()
        .args(["sim", "--controller", "smc@1,t=0.01005", "--out"])
        .arg(d.join("t.mcap"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("[plant] `step`") && e.contains("0.01005"), "{e}");
    ok(excavlog()
        .args([
            "sim",
            "--controller",
            "smc@1,t=0.02",
            "--duration",
            "2",
            "--out",
        ])
        .arg(d.join("t2.mcap"))
        .output()
        .unwrap());

    let record = |name: &str, toml: &str| -> Output {
        let cfg = d.join(format!("{name}.toml"));
        std::fs::write(&cfg, toml).unwrap();
        excavlog()
            .args([
                "record",
                "--bus",
                "sim",
                "--fast",
                "--duration",
                "1",
                "--config",
            ])
            .arg(&cfg)
            .arg("--out")
            .arg(d.join(name))
            .output()
            .unwrap()
    };
    ok(record("odd-period", "[model]\nperiod = 0.0123\n"));
    let o = record(
        "badmachine",
        "[machine]\nmodel = \"swing-compressible\"\n[machine.compressible]\nbulk_modulus = -1.0\n",
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("badmachine.toml: [machine]") && e.contains("bulk_modulus"),
        "{e}"
    );
    assert!(!e.contains("[model]"), "{e}");

    let cfg = d.join("comp.toml");
    std::fs::write(
        &cfg,
        "name = \"c\"\n[machine]\nmodel = \"swing-compressible\"\ninertia = \"experiment\"\n",
    )
    .unwrap();
    let out = d.join("back.mcap");
    ok(excavlog()
        .args(["sim", "--machine", "paper-swing", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap());
    assert_eq!(machine_meta(&out).unwrap()["model"], "paper-swing");
}
