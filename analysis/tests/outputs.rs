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

fn golden(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../logs")
        .join(name)
}

/// (width, height, RGB rows) of a PNG written by the report.
fn decode(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(path).expect("png"),
    ));
    let mut r = dec.read_info().expect("png header");
    let mut buf = vec![0; r.output_buffer_size().expect("size")];
    let info = r.next_frame(&mut buf).expect("png frame");
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn report_score_table_has_t_sliding_and_shows_holds_as_holds() {
    let dir = tempfile::tempdir().expect("tempdir");
    // The fault log: a hold before the operator engages and one mid-run.
    let (runs, errors) = open_all(&[golden("extended-B-fault.mcap")]);
    assert!(errors.is_empty(), "{errors:?}");
    let holds = runs[0].scores.iter().filter(|s| s.hold).count();
    assert!(holds >= 2, "the fault log has holds");
    let r = report(&runs, &dir.path().join("report")).expect("reports");
    let html = std::fs::read_to_string(&r.index).expect("html");
    let table = &html[html.find("<table id=scores>").expect("score table")..];
    let table = &table[..table.find("</table>").expect("end")];
    assert!(
        table.contains("<th>t_sliding</th>"),
        "t_sliding in the header"
    );
    let header = &table[..table.find("</tr>").expect("header row")];
    assert_eq!(
        header.matches("<th").count(),
        2 + scores::SegmentScores::FIELDS,
        "run, segment and every score: {header}"
    );
    let hold_rows: Vec<&str> = table
        .split("<tr")
        .filter(|r| r.starts_with(" class=hold"))
        .collect();
    assert_eq!(hold_rows.len(), holds, "one hold row per hold segment");
    for row in &hold_rows {
        assert!(row.contains("not scored"), "{row}");
        // run, segment, p_d and the note: no score cells.
        assert_eq!(row.matches("<td").count(), 4, "{row}");
    }
    // Scored rows have every score, t_sliding among them.
    let s = runs[0]
        .scores
        .iter()
        .find(|s| !s.hold)
        .expect("a scored segment");
    let ts = analysis::report::esc(&scores::table::num(s.t_sliding));
    assert!(
        table.contains(&format!("<td>{ts}</td>")),
        "t_sliding {ts} in a row"
    );
}

#[test]
fn report_of_twelve_runs_keeps_every_run_in_every_figure() {
    let dir = tempfile::tempdir().expect("tempdir");
    let logs: Vec<_> = (0..12)
        .map(|i| {
            common::sim_log(
                dir.path(),
                &format!("run-{i:02}"),
                0.3,
                0.15 + 0.025 * i as f64,
                4.0,
            )
        })
        .collect();
    let (runs, errors) = open_all(&logs);
    assert!(errors.is_empty(), "{errors:?}");
    let out = dir.path().join("report");
    let r = report(&runs, &out).expect("reports");
    let html = std::fs::read_to_string(&r.index).expect("html");
    assert_eq!(r.figures.len(), 14, "predictor, overlay and 12 runs");
    // Every run has its style in the page's run table.
    assert_eq!(html.matches("<span class=sw data-run=").count(), 12);
    // predictor.png: a panel per run (3 rows of 4), none silently dropped.
    let (w, h, _) = decode(&out.join("predictor.png"));
    assert_eq!((w, h), (1200, 3 * analysis::plot::PREDICTOR_ROW));
    assert!(!html.contains("predictor-left-out"));
    // overlay.png: the legend below the panels, each run's colour drawn there.
    let (w, h, rgb) = decode(&out.join("overlay.png"));
    assert!(h > analysis::plot::PANELS_HEIGHT + 5 * analysis::plot::LEGEND_ROW);
    let legend = &rgb[(analysis::plot::PANELS_HEIGHT * w * 3) as usize..];
    for i in 0..12 {
        let c = analysis::plot::run_stroke(i).color;
        let hits = legend
            .chunks(3)
            .filter(|p| p[0] == c.0 && p[1] == c.1 && p[2] == c.2)
            .count();
        assert!(hits >= 20, "run {i}'s swatch in the legend: {hits} pixels");
    }
    // ... and every run's colour in the panels too (the angle panel alone would do).
    let panels = &rgb[..(analysis::plot::PANELS_HEIGHT * w * 3) as usize];
    for i in 0..12 {
        let c = analysis::plot::run_stroke(i).color;
        assert!(
            panels
                .chunks(3)
                .any(|p| p[0] == c.0 && p[1] == c.1 && p[2] == c.2),
            "run {i} drawn"
        );
    }
}

/// A run whose deadtime cannot be told from its log (a 0.05° step under 2e-3 rad/s of
/// gyro noise) says so in the report, with no suggested `Td_hat` (not "NaN").
#[test]
fn report_says_not_identifiable_and_suggests_nothing() {
    use plant::{Scenario, SetpointStep};
    let dir = tempfile::tempdir().expect("tempdir");
    let mut s = Scenario {
        name: "small".into(),
        duration: 6.0,
        seed: 11,
        setpoints: vec![SetpointStep {
            t: 0.0,
            p_d: 0.05f64.to_radians(),
        }],
        ..Scenario::default()
    };
    s.plant.realism.gyro_noise_std = 2e-3;
    let ctl = s.build_controller().expect("controller");
    let id = controller::Controller::identity(&ctl).clone();
    let trace = plant::simulate(&s).expect("simulates");
    let path = dir.path().join("small.mcap");
    runlog::write_trace(&path, &s, &id, &trace, schema::RunKind::Sim).expect("writes");
    let (runs, errors) = open_all(&[path]);
    assert!(errors.is_empty(), "{errors:?}");
    let r = report(&runs, &dir.path().join("report")).expect("reports");
    let html = std::fs::read_to_string(&r.index).expect("html");
    let section = &html[html.find("Deadtime and predictor").expect("section")..];
    let section = &section[..section.find("</table>").expect("end")];
    assert!(section.contains("no: not identifiable"), "{section}");
    assert!(!section.contains("NaN"), "{section}");
}
