//! Rerun recordings, HTML reports and bad input (issue 5, items 2, 3 and 5).

mod common;

use analysis::load::{open_all, LoadedRun};
use analysis::report::report;
use analysis::view::{view, Sink};

#[test]
fn view_saves_an_rrd_with_several_runs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let a = common::sim_log(dir.path(), "run-a", 0.3, 0.3, 3.0);
    let (b, _) = common::recorder_like_log(dir.path(), "trial-b");
    let (runs, errors) = open_all(&[a, b]);
    assert!(errors.is_empty());
    let out = dir.path().join("out").join("x.rrd");
    view(&runs, &Sink::Save(out.clone())).expect("saves");
    let bytes = std::fs::read(&out).expect("rrd");
    assert!(bytes.len() > 10_000, "{} bytes", bytes.len());
    assert_eq!(&bytes[..4], b"RRF2", "rrd magic");
    let leftovers: Vec<_> = std::fs::read_dir(out.parent().expect("dir"))
        .expect("dir")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty());
}

#[test]
fn report_writes_a_self_contained_page_and_figures() {
    let dir = tempfile::tempdir().expect("tempdir");
    let a = common::sim_log(dir.path(), "r-a", 0.3, 0.3, 4.0);
    let b = common::sim_log(dir.path(), "r-b", 0.3, 0.15, 4.0);
    let (runs, _) = open_all(&[a, b]);
    let out = dir.path().join("report");
    let r = report(&runs, &out).expect("reports");
    let html = std::fs::read_to_string(&r.index).expect("html");
    assert!(html.contains("sigma_rms") && html.contains("r-a") && html.contains("r-b"));
    assert!(html.contains("data:image/png;base64,"));
    assert!(
        !html.contains("http://") && !html.contains("https://"),
        "no network references"
    );
    // overlay + two runs + predictor histogram
    assert_eq!(r.figures.len(), 4, "{:?}", r.figures);
    for f in &r.figures {
        let png = std::fs::read(f).expect("png");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    }
}

#[test]
fn bad_inputs_name_the_file_and_say_what_is_wrong() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("missing.mcap");
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").expect("write");
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"this is not an mcap file at all").expect("write");
    let good = common::sim_log(dir.path(), "good", 0.3, 0.3, 1.0);
    let cut = dir.path().join("cut.mcap");
    let bytes = std::fs::read(&good).expect("read");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    for (p, what) in [
        (&missing, "No such file"),
        (&empty, "empty"),
        (&junk, "not an MCAP file"),
        (&cut, "truncated"),
        (&dir.path().to_path_buf(), "directory"),
    ] {
        let e = LoadedRun::open(p, "x".into()).expect_err("refused");
        let msg = analysis::error::describe(&e);
        assert!(msg.contains(&p.display().to_string()), "{msg}");
        assert!(msg.contains(what), "{msg}");
    }
    // A DBC that does not parse is an error naming the log and the attachment.
    let path = dir.path().join("bad-dbc.mcap");
    let mut w = schema::LogWriter::create(
        &path,
        &schema::RunMetadata::with_kind(schema::RunKind::Record),
    )
    .expect("create");
    w.write_can_rx(1, &common::gyro_frame(0.1, 0)).expect("rx");
    w.attach("machine.dbc", "text/plain", b"BO_ nonsense here")
        .expect("attach");
    w.finish().expect("finish");
    let run = LoadedRun::open(&path, "bad-dbc".into()).expect("loads: no ticks is not an error");
    assert!(run.run.is_none());
    let e = analysis::export::export_run(&run, &dir.path().join("ds")).expect_err("refused");
    let msg = analysis::error::describe(&e);
    assert!(
        msg.contains("bad-dbc.mcap") && msg.contains("machine.dbc"),
        "{msg}"
    );
    // Identify on a log with no ticks says so.
    let e = analysis::identify::identify(&run, &Default::default()).expect_err("refused");
    assert!(e.to_string().contains("not a controlled run"), "{e}");
}
