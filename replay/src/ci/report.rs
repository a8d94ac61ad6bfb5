//! The gate's outputs: the summary table as text, JUnit XML and markdown.

use super::{Case, CiReport, LogResult, Status, MANIFEST};

fn status_word(s: Status) -> &'static str {
    match s {
        Status::Pass => "PASS",
        Status::Fail => "FAIL",
        Status::Error => "ERROR",
    }
}

const CASE_COLUMNS: [(&str, &str); 4] = [
    ("open_loop", "open loop"),
    ("recorded_scores", "recorded"),
    ("closed_loop_scores", "closed loop"),
    ("fidelity", "fidelity"),
];

fn summary_rows(r: &CiReport) -> Vec<Vec<String>> {
    r.logs
        .iter()
        .map(|l| {
            let mut row = vec![l.file.clone()];
            for (c, _) in CASE_COLUMNS {
                row.push(l.case(c).map_or("-".to_string(), |c| {
                    if c.status == Status::Error {
                        "error".to_string()
                    } else {
                        c.summary.clone()
                    }
                }));
            }
            let cands: Vec<&Case> = l
                .cases
                .iter()
                .filter(|c| c.name.starts_with("candidate "))
                .collect();
            row.push(if cands.is_empty() {
                "-".into()
            } else {
                let bad = cands.iter().filter(|c| c.status != Status::Pass).count();
                format!("{}/{} ok", cands.len() - bad, cands.len())
            });
            row.push(status_word(l.status()).into());
            row
        })
        .collect()
}

const SUMMARY_HEADERS: [&str; 7] = [
    "log",
    "open loop",
    "recorded",
    "closed loop",
    "fidelity",
    "candidates",
    "verdict",
];

/// The summary table and every finding, as text.
pub fn report_text(r: &CiReport) -> String {
    let mut s = scores::table::render(&SUMMARY_HEADERS, &summary_rows(r));
    for l in &r.logs {
        for c in &l.cases {
            if c.status != Status::Pass || !c.details.is_empty() {
                for d in &c.details {
                    s.push_str(&format!(
                        "{} [{}] {}: {d}\n",
                        status_word(c.status),
                        l.file,
                        c.name
                    ));
                }
            }
        }
    }
    if r.bless {
        s.push_str(&format!("--bless: {} change(s)\n", r.changes.len()));
        for c in &r.changes {
            s.push_str(&format!("  {c}\n"));
        }
        if !r.refused.is_empty() {
            s.push_str(&format!(
                "--bless refused: {} error(s) or divergence(s) cannot be blessed; manifest \
                 unchanged\n",
                r.refused.len()
            ));
            for c in &r.refused {
                s.push_str(&format!("  {c}\n"));
            }
        } else if r.unblessed > 0 {
            s.push_str(&format!(
                "--bless: {} regressed case(s) not written: rerun with --bless \
                 --accept-regressions to record them; manifest unchanged\n",
                r.unblessed
            ));
        } else if r.blessed {
            s.push_str(&format!("rewrote {}\n", r.dir.join(MANIFEST).display()));
        } else {
            s.push_str("manifest unchanged\n");
        }
    }
    let (p, f, e) = r.counts();
    s.push_str(&format!(
        "{} logs: {p} passed, {f} failed, {e} errors ({:.2} s)\n",
        r.logs.len(),
        r.time
    ));
    s
}

/// Whether XML 1.0 allows `c` in a document (its `Char` production).
pub(super) fn xml_char(c: char) -> bool {
    matches!(c as u32, 0x9 | 0xA | 0xD | 0x20..=0xD7FF | 0xE000..=0xFFFD | 0x10000..=0x10FFFF)
}

/// Escapes `s` for XML text and attributes; characters XML cannot hold become U+FFFD.
pub(super) fn xml_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if !xml_char(c) => o.push('\u{FFFD}'),
            c => o.push(c),
        }
    }
    o
}

/// The report as JUnit XML: one test suite, one test case per log and check.
pub fn report_junit(r: &CiReport) -> String {
    let cases: Vec<(&LogResult, &Case)> = r
        .logs
        .iter()
        .flat_map(|l| l.cases.iter().map(move |c| (l, c)))
        .collect();
    let fails = cases
        .iter()
        .filter(|(_, c)| c.status == Status::Fail)
        .count();
    let errs = cases
        .iter()
        .filter(|(_, c)| c.status == Status::Error)
        .count();
    let mut s = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    s.push_str(&format!(
        "<testsuites name=\"excavlog replay ci\" tests=\"{}\" failures=\"{fails}\" errors=\"{errs}\" time=\"{:.3}\">\n",
        cases.len(),
        r.time
    ));
    s.push_str(&format!(
        "  <testsuite name=\"{}\" tests=\"{}\" failures=\"{fails}\" errors=\"{errs}\" time=\"{:.3}\">\n",
        xml_escape(&r.dir.display().to_string()),
        cases.len(),
        r.time
    ));
    for (l, c) in cases {
        let class = format!("replay.{}", l.file.trim_end_matches(".mcap"));
        s.push_str(&format!(
            "    <testcase classname=\"{}\" name=\"{}\" time=\"{:.4}\"",
            xml_escape(&class),
            xml_escape(&c.name),
            c.time
        ));
        let body = xml_escape(&c.details.join("\n"));
        match c.status {
            Status::Pass if c.details.is_empty() => s.push_str("/>\n"),
            Status::Pass => s.push_str(&format!(
                ">\n      <system-out>{body}</system-out>\n    </testcase>\n"
            )),
            Status::Fail => s.push_str(&format!(
                ">\n      <failure message=\"{}\">{body}</failure>\n    </testcase>\n",
                xml_escape(&c.summary)
            )),
            Status::Error => s.push_str(&format!(
                ">\n      <error message=\"{}\">{body}</error>\n    </testcase>\n",
                xml_escape(c.details.first().map_or("error", String::as_str))
            )),
        }
    }
    s.push_str("  </testsuite>\n</testsuites>\n");
    s
}

fn md_cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The report as markdown: verdict, summary table, findings, blessed changes.
pub fn report_markdown(r: &CiReport) -> String {
    let (p, f, e) = r.counts();
    let verdict = match r.exit_code() {
        0 => "passed",
        1 => "FAILED",
        _ => "ERROR",
    };
    let mut s = format!(
        "# Replay CI: {verdict}\n\n{} golden logs in `{}`: {p} passed, {f} failed, {e} errors ({:.2} s).\n\n",
        r.logs.len(),
        r.dir.display(),
        r.time
    );
    s.push_str(&format!("| {} |\n", SUMMARY_HEADERS.join(" | ")));
    s.push_str(&format!("|{}\n", "---|".repeat(SUMMARY_HEADERS.len())));
    for row in summary_rows(r) {
        let cells: Vec<String> = row.iter().map(|c| md_cell(c)).collect();
        s.push_str(&format!("| {} |\n", cells.join(" | ")));
    }
    let findings: Vec<String> = r
        .logs
        .iter()
        .flat_map(|l| {
            l.cases.iter().flat_map(move |c| {
                c.details.iter().map(move |d| {
                    format!(
                        "- **{}** `{}` {}: {}",
                        status_word(c.status),
                        l.file,
                        c.name,
                        md_cell(d)
                    )
                })
            })
        })
        .collect();
    if !findings.is_empty() {
        s.push_str("\n## Findings\n\n");
        s.push_str(&findings.join("\n"));
        s.push('\n');
    }
    if !r.refused.is_empty() {
        s.push_str("\n## Bless refused (manifest unchanged)\n\n");
        for c in &r.refused {
            s.push_str(&format!("- {}\n", md_cell(c)));
        }
    } else if r.unblessed > 0 {
        s.push_str(&format!(
            "\n{} regressed case(s) not blessed: `--bless --accept-regressions` records them.\n",
            r.unblessed
        ));
    }
    if !r.changes.is_empty() {
        s.push_str(if r.blessed {
            "\n## Blessed changes\n\n"
        } else {
            "\n## Changes (not written)\n\n"
        });
        for c in &r.changes {
            s.push_str(&format!("- {}\n", md_cell(c)));
        }
    }
    s.push_str("\n## Logs\n\n");
    for l in &r.logs {
        s.push_str(&format!("- `{}`: {}\n", l.file, md_cell(&l.description)));
    }
    s
}
