//! End-to-end tests of `excavlog replay` through the binary: check (exit codes, first
//! divergent tick), sim (JSON contract, logs written, exact reproduction), sweep (text,
//! JSON, CSV, Monte Carlo), ci (bless, regressions, divergences, JUnit and markdown), bad
//! input (exit 2 naming the file or key, never a panic), and the golden logs themselves.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

fn run(args: &[&str]) -> Output {
    excavlog().args(args).output().unwrap()
}

fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A simulated log: `excavlog sim` with `args`.
fn sim(dir: &Path, name: &str, args: &[&str]) -> PathBuf {
    let path = dir.join(name);
    let mut a = vec!["sim"];
    a.extend_from_slice(args);
    a.push("--out");
    let p = path.to_str().unwrap().to_string();
    a.push(&p);
    let o = run(&a);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    path
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn json(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}\n{}", stdout(o), stderr(o)))
}

#[test]
fn check_is_bit_exact_on_an_unmodified_log_and_finds_the_first_divergent_tick() {
    let dir = tempfile::tempdir().unwrap();
    let log = sim(dir.path(), "ref.mcap", &["--duration", "5"]);
    let o = run(&["replay", "check", s(&log)]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("EQUAL"), "{}", stdout(&o));

    let o = run(&["replay", "check", s(&log), "--json"]);
    assert_eq!(code(&o), 0);
    let v = json(&o);
    assert_eq!(v["equal"], true);
    let r = &v["results"][0];
    assert_eq!(r["same_as_recorded"], true);
    assert_eq!(r["tol"], 0.0);
    for var in r["variables"].as_array().unwrap() {
        assert_eq!(var["max_abs"], 0.0, "{var}");
        assert_eq!(var["divergent_ticks"], 0, "{var}");
    }

    // td_hat modified: divergent, exit 1, first at the first tick the gyro reads motion.
    let moving = schema::Log::open(&log)
        .unwrap()
        .ticks()
        .iter()
        .find(|(_, t)| t.v != 0.0)
        .unwrap()
        .1
        .tick;
    let o = run(&[
        "replay",
        "check",
        s(&log),
        "--controller",
        "smc@1,td_hat=0.4",
        "--json",
    ]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let v = json(&o);
    assert_eq!(v["equal"], false);
    let r = &v["results"][0];
    assert_eq!(r["controller"]["name"], "smc");
    assert_eq!(r["controller"]["version"], 1);
    assert_eq!(r["controller"]["params_hash"].as_str().unwrap().len(), 16);
    assert_eq!(r["first_divergence"]["tick"], moving);
    let t = r["first_divergence"]["t"].as_f64().unwrap();
    assert!((t - moving as f64 * 0.01).abs() < 1e-9);
    let p_hat = r["variables"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["variable"] == "p_hat")
        .unwrap();
    assert_eq!(p_hat["first_divergent_tick"], moving);
    assert!(p_hat["max_abs"].as_f64().unwrap() > 0.0);
    assert!(p_hat["max_rel"].as_f64().unwrap() > 0.0);

    // Text form names the variable and tick.
    let o = run(&[
        "replay",
        "check",
        s(&log),
        "--controller",
        "smc@1,td_hat=0.4",
    ]);
    assert_eq!(code(&o), 1);
    assert!(
        stdout(&o).contains(&format!("DIVERGENT: first at tick {moving}")),
        "{}",
        stdout(&o)
    );

    // A tolerance larger than every difference makes it equal.
    let o = run(&[
        "replay",
        "check",
        s(&log),
        "--controller",
        "smc@1,td_hat=0.4",
        "--tol",
        "1e9",
    ]);
    assert_eq!(code(&o), 0, "{}", stdout(&o));
}

#[test]
fn sim_reproduces_the_recorded_run_and_compares_variants() {
    let dir = tempfile::tempdir().unwrap();
    let log = sim(dir.path(), "ref.mcap", &[]);
    let out = dir.path().join("cf");
    let variants = dir.path().join("variants.toml");
    std::fs::write(
        &variants,
        "[[variant]]\nlabel = \"shorter look-ahead\"\ncontroller = \"smc@1\"\nparams = { td_hat = 0.2 }\n",
    )
    .unwrap();
    let o = run(&[
        "replay",
        "sim",
        s(&log),
        "--controller",
        "smc-satvel@1,v_max=0.5",
        "--controller-file",
        s(&variants),
        "--out",
        s(&out),
        "--json",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v = json(&o);
    let arr = v.as_array().unwrap();
    // recorded, baseline, 2 variants x (baseline window, own window).
    assert_eq!(arr.len(), 6);
    let spec_keys = [
        "p_d",
        "t_reach",
        "t_sliding",
        "sigma_rms",
        "sigma_max",
        "penetration",
        "final_error",
        "settle_time",
        "overshoot",
        "u_tv",
        "u_sign_changes",
        "pred_rmse",
    ];
    let (rec, base) = (&arr[0], &arr[1]);
    assert_eq!(rec["run"], "recorded");
    assert_eq!(rec["window"], "own");
    assert_eq!(base["run"], "baseline");
    for k in spec_keys {
        assert!(rec.get(k).is_some() && arr[2].get(k).is_some(), "{k}");
        assert_eq!(
            rec[k], base[k],
            "baseline reproduces the recorded {k} exactly"
        );
    }
    assert_eq!(base["t_reach"], 1.59);
    assert_eq!(base["plant_fidelity"]["pos_rms"], 0.0);
    assert_eq!(base["plant_fidelity"]["vel_rms"], 0.0);
    assert_eq!(arr[2]["run"]["name"], "smc-satvel");
    assert_eq!(arr[2]["run"]["version"], 1);
    assert_eq!(arr[2]["run"]["overrides"]["v_max"], 0.5);
    assert_eq!(arr[2]["window"], "baseline");
    assert_eq!(arr[3]["window"], "own");
    assert_eq!(arr[4]["run"]["label"], "shorter look-ahead");
    assert!(arr[2]["ratio_to_baseline"]["sigma_rms"].as_f64().is_some());
    // Each run is a log in the common format, scored like any other.
    for row in &arr[1..] {
        let p = row["log"].as_str().unwrap();
        assert!(Path::new(p).exists(), "{p}");
    }
    let o = run(&["score", arr[1]["log"].as_str().unwrap(), "--json"]);
    assert_eq!(code(&o), 0);
    let sc = json(&o);
    assert_eq!(sc[0]["sigma_rms"], base["sigma_rms"]);
    let o = run(&["replay", "check", arr[3]["log"].as_str().unwrap()]);
    assert_eq!(
        code(&o),
        0,
        "a counterfactual log replays to itself: {}",
        stdout(&o)
    );
    let leftovers: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().ends_with(".partial"))
        .collect();
    assert!(leftovers.is_empty());

    // The table names every variant by name, version and hash, with the fidelity.
    let o = run(&[
        "replay",
        "sim",
        s(&log),
        "--controller",
        "smc@1,h=2",
        "--out",
        s(&out),
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let t = stdout(&o);
    assert!(
        t.contains("smc@1,h=2") && t.contains("smc@1#") && t.contains("plant fidelity"),
        "{t}"
    );
}

#[test]
fn sweep_prints_text_json_and_csv_best_first() {
    let dir = tempfile::tempdir().unwrap();
    let log = sim(dir.path(), "ref.mcap", &["--duration", "8"]);
    let o = run(&[
        "replay",
        "sweep",
        s(&log),
        "--grid",
        "td_hat=0,0.3,0.35",
        "--json",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v = json(&o);
    let arr = v.as_array().unwrap();
    assert_eq!(arr.len(), 3);
    let means: Vec<f64> = arr
        .iter()
        .map(|r| r["sigma_rms_mean"].as_f64().unwrap_or(f64::INFINITY))
        .collect();
    assert!(means.windows(2).all(|w| w[0] <= w[1]), "{means:?}");
    assert!(arr.iter().any(|r| r["baseline"] == true));

    let o = run(&[
        "replay",
        "sweep",
        s(&log),
        "--grid",
        "td_hat=0.2,0.3",
        "--grid",
        "h=1.5,2",
        "--csv",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let csv = stdout(&o);
    let head = csv.lines().next().unwrap();
    assert!(
        head.contains(",td_hat,h,") && head.contains("sigma_rms_mean"),
        "{head}"
    );
    assert_eq!(csv.lines().count(), 1 + 4);

    let file = dir.path().join("mc.txt");
    let o = run(&[
        "replay",
        "sweep",
        s(&log),
        "--monte-carlo",
        "4",
        "--perturb",
        "15%",
        "--seed",
        "2",
        "--out",
        s(&file),
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(
        text.contains("4/4") && text.contains("Monte Carlo"),
        "{text}"
    );

    let o = run(&["replay", "sweep", s(&log), "--grid", "bogus=1,2"]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("bogus"), "{}", stderr(&o));
    let o = run(&[
        "replay",
        "sweep",
        s(&log),
        "--monte-carlo",
        "3",
        "--perturb",
        "200%",
    ]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("--perturb"), "{}", stderr(&o));
}

/// Copies a log, applying `edit` to its ticks.
fn rewrite(src: &Path, dst: &Path, edit: impl Fn(&mut schema::pb::Tick)) {
    let log = schema::Log::open(src).unwrap();
    let mut meta = schema::RunMetadata::new();
    for (k, v) in log.metadata() {
        if k != schema::keys::SCHEMA_VERSION {
            meta.set(k.clone(), v.clone());
        }
    }
    let mut w = schema::LogWriter::create(dst, &meta).unwrap();
    for (ns, t) in log.ticks() {
        let mut t = *t;
        edit(&mut t);
        w.write_tick(*ns, &t).unwrap();
    }
    for (ns, p) in log.plant_states() {
        w.write_plant_state(*ns, p).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn ci_blesses_then_catches_regressions_and_divergences() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("golden");
    std::fs::create_dir_all(&g).unwrap();
    sim(&g, "a.mcap", &["--duration", "6"]);
    sim(
        &g,
        "b.mcap",
        &["--duration", "6", "--pose", "flexed", "--setting", "C"],
    );

    // No manifest: an error, naming it.
    let o = run(&["replay", "ci", s(&g)]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("manifest.toml"), "{}", stderr(&o));

    let o = run(&["replay", "ci", s(&g), "--bless"]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    assert!(
        stdout(&o).contains("a.mcap: added to the manifest"),
        "{}",
        stdout(&o)
    );
    let manifest = g.join("manifest.toml");
    assert!(manifest.exists());

    let junit = dir.path().join("out/junit.xml");
    let md = dir.path().join("out/report.md");
    let o = run(&[
        "replay",
        "ci",
        s(&g),
        "--junit",
        s(&junit),
        "--markdown",
        s(&md),
    ]);
    assert_eq!(code(&o), 0, "{}", stdout(&o));
    let x = std::fs::read_to_string(&junit).unwrap();
    assert!(
        x.starts_with("<?xml") && x.contains("failures=\"0\"") && x.contains("name=\"open_loop\""),
        "{x}"
    );
    assert!(std::fs::read_to_string(&md)
        .unwrap()
        .contains("# Replay CI: passed"));

    // Make an expectation better than what the log gives: a regression, exit 1.
    let text = std::fs::read_to_string(&manifest).unwrap();
    let m: toml::Value = toml::from_str(&text).unwrap();
    let want = m["log"][0]["closed_loop"][0]["sigma_rms"]
        .as_float()
        .unwrap();
    let tampered = text.replacen(
        &format!("sigma_rms = {want}"),
        &format!("sigma_rms = {}", want * 0.9),
        2,
    );
    assert_ne!(tampered, text);
    std::fs::write(&manifest, &tampered).unwrap();
    let o = run(&["replay", "ci", s(&g), "--junit", s(&junit)]);
    assert_eq!(code(&o), 1, "{}", stdout(&o));
    assert!(
        stdout(&o).contains("sigma_rms") && stdout(&o).contains("regressed"),
        "{}",
        stdout(&o)
    );
    assert!(std::fs::read_to_string(&junit)
        .unwrap()
        .contains("<failure"));
    // A loosened tolerance accepts it.
    let loose = tampered.replacen(
        "[[log]]",
        "[tolerance.keys.sigma_rms]\nrel = 0.2\n\n[[log]]",
        1,
    );
    std::fs::write(&manifest, &loose).unwrap();
    let o = run(&["replay", "ci", s(&g)]);
    assert_eq!(code(&o), 0, "{}", stdout(&o));
    // Bless says what changed and restores a passing manifest; a regression needs
    // --accept-regressions to be written.
    std::fs::write(&manifest, &tampered).unwrap();
    let o = run(&["replay", "ci", s(&g), "--bless"]);
    assert_eq!(code(&o), 1, "{}", stdout(&o));
    assert!(
        stdout(&o).contains("--accept-regressions"),
        "{}",
        stdout(&o)
    );
    assert_eq!(std::fs::read_to_string(&manifest).unwrap(), tampered);
    let o = run(&["replay", "ci", s(&g), "--bless", "--accept-regressions"]);
    assert_eq!(code(&o), 0);
    assert!(
        stdout(&o).contains("sigma_rms:") && stdout(&o).contains("->"),
        "{}",
        stdout(&o)
    );
    assert_eq!(code(&run(&["replay", "ci", s(&g)])), 0);

    // An output that differs from the recording: open-loop divergence, not blessable.
    let b = g.join("b.mcap");
    let tmp = dir.path().join("b2.mcap");
    rewrite(&b, &tmp, |t| {
        if t.tick == 77 {
            t.u_ctrl += 1e-9;
            t.u += 1e-9;
        }
    });
    std::fs::rename(&tmp, &b).unwrap();
    for bless in [false, true] {
        let mut args = vec!["replay", "ci", s(&g)];
        if bless {
            args.push("--bless");
        }
        let o = run(&args);
        // Blessing is refused (exit 2, naming it).
        assert_eq!(code(&o), if bless { 2 } else { 1 }, "{}", stdout(&o));
        assert!(stdout(&o).contains("diverged at tick 77"), "{}", stdout(&o));
        assert!(
            !bless || stdout(&o).contains("--bless refused"),
            "{}",
            stdout(&o)
        );
    }

    // A log the manifest does not know fails; a missing one is an error.
    sim(&g, "c.mcap", &["--duration", "2"]);
    let o = run(&["replay", "ci", s(&g)]);
    assert!(stdout(&o).contains("not in manifest"), "{}", stdout(&o));
    std::fs::remove_file(g.join("a.mcap")).unwrap();
    let o = run(&["replay", "ci", s(&g)]);
    assert_eq!(code(&o), 2);
    assert!(
        stdout(&o).contains("a.mcap") && stdout(&o).contains("not found"),
        "{}",
        stdout(&o)
    );
}

#[test]
fn bad_input_exits_2_naming_the_file_or_key_without_panicking() {
    let dir = tempfile::tempdir().unwrap();
    let good = sim(dir.path(), "good.mcap", &["--duration", "1"]);
    let bytes = std::fs::read(&good).unwrap();
    let mut files = vec![
        ("empty.mcap", Vec::new()),
        ("text.mcap", b"not a log at all".to_vec()),
        ("cut.mcap", bytes[..bytes.len() * 2 / 3].to_vec()),
    ];
    let mut flipped = bytes.clone();
    let i = flipped.len() / 2;
    flipped[i] ^= 0xff;
    files.push(("flipped.mcap", flipped));
    for (name, b) in &files {
        let p = dir.path().join(name);
        std::fs::write(&p, b).unwrap();
        for sub in ["check", "sim", "sweep"] {
            let out = dir.path().join(format!("out-{name}-{sub}"));
            let mut args = vec!["replay", sub, s(&p)];
            if sub == "sim" {
                args.extend(["--out", s(&out)]);
            }
            let o = run(&args);
            assert_eq!(code(&o), 2, "{sub} {name}: {}", stderr(&o));
            let e = stderr(&o);
            assert!(e.contains(name), "{sub} {name}: {e}");
            assert!(!e.contains("panicked"), "{sub} {name}: {e}");
            assert!(!out.exists() || std::fs::read_dir(&out).unwrap().next().is_none());
        }
    }
    let missing = dir.path().join("nope.mcap");
    let o = run(&["replay", "check", s(&missing)]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("nope.mcap"));

    for (spec, needle) in [
        ("pid@1", "pid@1"),
        ("smc@9", "smc@9"),
        ("smc@1,zeta=3", "zeta"),
        ("smc@1,td_hat=-1", "td_hat"),
        ("smc@x", "smc@x"),
        ("smc@1,v_max=0.3", "v_max"),
    ] {
        let o = run(&["replay", "check", s(&good), "--controller", spec]);
        assert_eq!(code(&o), 2, "{spec}");
        assert!(stderr(&o).contains(needle), "{spec}: {}", stderr(&o));
    }
    let vf = dir.path().join("v.toml");
    std::fs::write(&vf, "[[variant]]\ncontroller = \"smc@1\"\nparms = {}\n").unwrap();
    let o = run(&["replay", "sim", s(&good), "--controller-file", s(&vf)]);
    assert_eq!(code(&o), 2);
    assert!(
        stderr(&o).contains("v.toml") && stderr(&o).contains("parms"),
        "{}",
        stderr(&o)
    );
    let o = run(&["replay", "check", s(&good), "--tol", "-1"]);
    assert_eq!(code(&o), 2);

    // A log of a newer schema version.
    let newer = dir.path().join("newer.mcap");
    let log = schema::Log::open(&good).unwrap();
    let meta = schema::RunMetadata::new().with("controller", log.metadata()["controller"].clone());
    let mut w = schema::LogWriter::new(std::io::Cursor::new(Vec::new()), "x", &meta).unwrap();
    w.write_tick(0, &log.ticks()[0].1).unwrap();
    let mut raw = w.finish_into_inner().unwrap().into_inner();
    // Patch the schema_version value (this build's, one digit) to "9" in the metadata record.
    let mut pat = b"schema_version\x01\x00\x00\x00".to_vec();
    pat.extend_from_slice(schema::SCHEMA_VERSION.to_string().as_bytes());
    let pat = pat.as_slice();
    let at = raw.windows(pat.len()).position(|w| w == pat).unwrap();
    raw[at + pat.len() - 1] = b'9';
    // The data section's CRC no longer matches: mark it as not computed (0), as MCAP allows.
    let data_end = [0x0f, 4, 0, 0, 0, 0, 0, 0, 0];
    let de = raw.windows(9).rposition(|w| w == data_end).unwrap();
    raw[de + 9..de + 13].fill(0);
    std::fs::write(&newer, raw).unwrap();
    let o = run(&["replay", "check", s(&newer)]);
    assert_eq!(code(&o), 2);
    assert!(
        stderr(&o).contains("newer.mcap") && stderr(&o).contains("schema_version 9"),
        "{}",
        stderr(&o)
    );

    // A manifest that does not parse names itself.
    let g = dir.path().join("g");
    std::fs::create_dir_all(&g).unwrap();
    std::fs::write(
        g.join("manifest.toml"),
        "version = 1\n[[log]]\nfiel = \"x\"\n",
    )
    .unwrap();
    let o = run(&["replay", "ci", s(&g)]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("manifest.toml"), "{}", stderr(&o));
}

#[test]
fn the_golden_logs_pass_replay_ci() {
    let logs = Path::new(env!("CARGO_MANIFEST_DIR")).join("logs");
    if !logs.join("manifest.toml").exists() {
        eprintln!("no logs/manifest.toml: skipped");
        return;
    }
    let o = run(&["replay", "ci", s(&logs)]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("0 failed, 0 errors"), "{}", stdout(&o));
}
