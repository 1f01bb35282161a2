//! The replay's outputs: the timeline as CSV (one row per frame) and as a PNG figure (gaze
//! hits, dwell ratios against their thresholds, the gate and its edges over time, and when the
//! carton was really held where the recording says).

use std::path::Path;

use gazegate_api::v1;
use gazegate_recording::truth::Hold;
use gazegate_report::chart::{
    Axes, DrawResult, TAB10, legend, legend_line, markers, panel, shade_spans,
};
use gazegate_report::legend_dashed;
use gazegate_report::plotters::prelude::*;

use crate::error::{Error, Result};
use crate::stream::{Timeline, TimelineRow};

/// The CSV header (kept from the first replay version; tools read it by name).
pub const COLUMNS: [&str; 13] = [
    "frame",
    "timestamp_s",
    "image",
    "gaze_x_px",
    "gaze_y_px",
    "gaze_status",
    "chi_plus",
    "chi_minus",
    "r_on",
    "r_off",
    "gate",
    "edge",
    "latency_ms",
];

/// The `gaze_status` column's word.
pub fn status_name(s: v1::GazeStatus) -> &'static str {
    match s {
        v1::GazeStatus::Valid => "valid",
        v1::GazeStatus::Missing => "missing",
        v1::GazeStatus::Invalid => "invalid",
        v1::GazeStatus::OutOfFrame => "out_of_frame",
        v1::GazeStatus::Unspecified => "unspecified",
    }
}

/// The `edge` column's word ("" for none).
pub fn edge_name(e: v1::Edge) -> &'static str {
    match e {
        v1::Edge::Rising => "rising",
        v1::Edge::Falling => "falling",
        v1::Edge::None => "",
    }
}

/// Write the timeline CSV atomically.
pub fn write_csv(timeline: &Timeline, dest: &Path) -> Result<()> {
    let failed = |message: String| Error::Stream(format!("writing {}: {message}", dest.display()));
    let file = gazegate_report::AtomicFile::create(dest)?;
    let mut w = csv::Writer::from_writer(std::io::BufWriter::new(file));
    w.write_record(COLUMNS).map_err(|e| failed(e.to_string()))?;
    for row in &timeline.rows {
        let d = &row.decision;
        let opt = |v: Option<f64>| v.map(|v| format!("{v:.2}")).unwrap_or_default();
        w.write_record([
            d.frame_index.to_string(),
            format!("{:.4}", d.timestamp_s),
            row.source.clone(),
            opt(d.gaze_x_px),
            opt(d.gaze_y_px),
            status_name(d.gaze_status()).to_string(),
            u8::from(d.chi_plus).to_string(),
            u8::from(d.chi_minus).to_string(),
            format!("{:.4}", d.r_on),
            format!("{:.4}", d.r_off),
            u8::from(d.gate() == v1::GateLevel::On).to_string(),
            edge_name(d.edge()).to_string(),
            format!("{:.2}", d.latency_ms),
        ])
        .map_err(|e| failed(e.to_string()))?;
    }
    let buffered = w.into_inner().map_err(|e| failed(e.error().to_string()))?;
    buffered
        .into_inner()
        .map_err(|e| failed(e.error().to_string()))?
        .commit()?;
    Ok(())
}

/// Read a timeline CSV [`write_csv`] wrote (columns found by name, [`COLUMNS`]); the
/// detections and the session's parameters are not in it, so the figure drawn from it has no
/// threshold lines. A bad row is named by its line.
pub fn read_csv(path: &Path, layout: gazegate_recording::Layout) -> Result<Timeline> {
    let bad =
        |line: u64, message: String| Error::Stream(format!("{}:{line}: {message}", path.display()));
    // A timeline: 1 GiB at most, lines of 64 KiB (a regular file, from its size and as read).
    let bound = gazegate_report::bounded::FileBound::lines(1 << 30, 64 << 10);
    let file = gazegate_report::bounded::open(path, bound).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut reader = csv::Reader::from_reader(std::io::BufReader::new(file));
    let headers = reader.headers().map_err(|e| bad(1, e.to_string()))?.clone();
    let col = |name: &str| {
        headers.iter().position(|h| h == name).ok_or_else(|| {
            bad(
                1,
                format!("no `{name}` column: not a timeline written by `gazegate replay`"),
            )
        })
    };
    let (frame, time, gate) = (col("frame")?, col("timestamp_s")?, col("gate")?);
    // The rest may be missing from a hand-made timeline: empty fields then.
    let opt = |name: &str| headers.iter().position(|h| h == name);
    let (image, gx, gy, status) = (
        opt("image"),
        opt("gaze_x_px"),
        opt("gaze_y_px"),
        opt("gaze_status"),
    );
    let (chi_p, chi_m, r_on, r_off) =
        (opt("chi_plus"), opt("chi_minus"), opt("r_on"), opt("r_off"));
    let (edge, latency) = (opt("edge"), opt("latency_ms"));
    let mut rows: Vec<TimelineRow> = Vec::new();
    for record in reader.records() {
        let record =
            record.map_err(|e| bad(e.position().map_or(0, |p| p.line()), e.to_string()))?;
        let line = record.position().map_or(0, |p| p.line());
        let field = |c: Option<usize>| c.and_then(|c| record.get(c)).unwrap_or("");
        let number = |c: Option<usize>, name: &str| -> Result<Option<f64>> {
            match field(c) {
                "" => Ok(None),
                t => t
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .map(Some)
                    .ok_or_else(|| bad(line, format!("`{name}` {t:?} is not a number"))),
            }
        };
        let flag = |c: Option<usize>, name: &str| -> Result<bool> {
            match field(c) {
                "1" => Ok(true),
                "0" | "" => Ok(false),
                t => Err(bad(line, format!("`{name}` is {t:?}, not 0 or 1"))),
            }
        };
        let timestamp_s = number(Some(time), "timestamp_s")?
            .ok_or_else(|| bad(line, "`timestamp_s` is empty".into()))?;
        if rows
            .last()
            .is_some_and(|r| timestamp_s < r.decision.timestamp_s)
        {
            return Err(bad(line, format!("time {timestamp_s} goes backwards")));
        }
        let mut d = v1::FrameDecision {
            frame_index: field(Some(frame))
                .parse()
                .map_err(|_| bad(line, "`frame` is not a frame index".into()))?,
            timestamp_s,
            chi_plus: flag(chi_p, "chi_plus")?,
            chi_minus: flag(chi_m, "chi_minus")?,
            r_on: number(r_on, "r_on")?.unwrap_or(0.0),
            r_off: number(r_off, "r_off")?.unwrap_or(0.0),
            gaze_x_px: number(gx, "gaze_x_px")?,
            gaze_y_px: number(gy, "gaze_y_px")?,
            latency_ms: number(latency, "latency_ms")?.unwrap_or(0.0),
            ..Default::default()
        };
        d.set_gate(if flag(Some(gate), "gate")? {
            v1::GateLevel::On
        } else {
            v1::GateLevel::Off
        });
        d.set_edge(match field(edge) {
            "rising" => v1::Edge::Rising,
            "falling" => v1::Edge::Falling,
            _ => v1::Edge::None,
        });
        d.set_gaze_status(match field(status) {
            "valid" => v1::GazeStatus::Valid,
            "missing" => v1::GazeStatus::Missing,
            "invalid" => v1::GazeStatus::Invalid,
            "out_of_frame" => v1::GazeStatus::OutOfFrame,
            _ => v1::GazeStatus::Unspecified,
        });
        rows.push(TimelineRow {
            source: field(image).to_string(),
            decision: d,
        });
    }
    if rows.is_empty() {
        return Err(bad(1, "no frames".into()));
    }
    Ok(Timeline {
        layout,
        params: v1::GateParams::default(),
        pace: crate::stream::Pace {
            frames_sent: rows.len(),
            ..Default::default()
        },
        rows,
        gaze_sent: (0, 0),
    })
}

/// Draw the timeline figure (1200 x 900 PNG, written atomically); `holds` (the truth, when the
/// recording has one) are shaded in every panel.
pub fn write_png(timeline: &Timeline, title: &str, holds: &[Hold], dest: &Path) -> Result<()> {
    let rows = &timeline.rows;
    let t = |r: &TimelineRow| r.decision.timestamp_s;
    let t0 = rows.first().map_or(0.0, t);
    let t1 = rows.last().map_or(1.0, t).max(t0 + 1e-3);
    let x = t0..t1;
    let (green, orange, grey, blue) = (TAB10[2], TAB10[1], TAB10[7], TAB10[0]);
    let edges = |e: v1::Edge| {
        rows.iter()
            .filter(|r| r.decision.edge() == e)
            .map(t)
            .collect::<Vec<f64>>()
    };
    let (rising, falling) = (edges(v1::Edge::Rising), edges(v1::Edge::Falling));
    let mut all_edges = rising.clone();
    all_edges.extend(&falling);
    let p = &timeline.params;
    let held: Vec<(f64, f64)> = holds.iter().map(|h| (h.grasp_s, h.release_s)).collect();
    gazegate_report::render_png(dest, 1200, 900, |root| -> DrawResult {
        root.fill(&WHITE)?;
        let panels = root.split_evenly((3, 1));

        let caption = format!(
            "{title}: gaze hits per frame (chi+ on a grasped box, chi- on a not-grasped one)"
        );
        let mut c = panel(
            &panels[0],
            &Axes {
                caption: &caption,
                x: x.clone(),
                y: -0.3..1.3,
                x_desc: "t [s]",
                y_desc: "hit",
            },
        )?;
        // The truth behind each panel, labelled once (in the gate's, where it is compared).
        shade_spans(&mut c, &held, -0.3..1.3, green, None)?;
        let hits = |pick: &dyn Fn(&v1::FrameDecision) -> bool, y: f64| {
            rows.iter()
                .filter(|r| pick(&r.decision))
                .map(move |r| (t(r), y))
                .collect::<Vec<_>>()
        };
        let lost = |d: &v1::FrameDecision| d.gaze_status() != v1::GazeStatus::Valid;
        for (points, colour, label) in [
            (
                hits(&|d: &v1::FrameDecision| d.chi_plus, 1.0),
                green,
                "chi+",
            ),
            (
                hits(&|d: &v1::FrameDecision| d.chi_minus, 0.5),
                orange,
                "chi-",
            ),
            (hits(&lost, 0.0), grey, "no valid gaze"),
        ] {
            c.draw_series(
                points
                    .into_iter()
                    .map(|xy| Circle::new(xy, 3, colour.filled())),
            )?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, colour.filled()));
        }
        legend(&mut c)?;

        let caption = "Dwell ratios r_on (mean chi+ over N_on) and r_off (mean chi- over N_off) against their thresholds (dashed)";
        let mut c = panel(
            &panels[1],
            &Axes {
                caption,
                x: x.clone(),
                y: 0.0..1.05,
                x_desc: "t [s]",
                y_desc: "ratio",
            },
        )?;
        shade_spans(&mut c, &held, 0.0..1.05, green, None)?;
        type Ratio = fn(&v1::FrameDecision) -> f64;
        let ratios: [(Ratio, _, _); 2] =
            [(|d| d.r_on, green, "r_on"), (|d| d.r_off, orange, "r_off")];
        for (value, colour, label) in ratios {
            c.draw_series(LineSeries::new(
                rows.iter().map(|r| (t(r), value(&r.decision))),
                colour.stroke_width(2),
            ))?
            .label(label)
            .legend(legend_line(colour));
        }
        // Thresholds in darker shades of their ratio's colour, dashed in the legend too.
        let (dark_green, dark_orange) = (RGBColor(0, 90, 0), RGBColor(166, 80, 0));
        for (rho, colour, label) in [
            (p.rho_on, dark_green, "rho_on"),
            (p.rho_off, dark_orange, "rho_off"),
        ] {
            if let Some(rho) = rho {
                c.draw_series(DashedLineSeries::new(
                    [(x.start, rho), (x.end, rho)],
                    8,
                    6,
                    colour.stroke_width(2),
                ))?
                .label(format!("{label} = {rho}"))
                .legend(legend_dashed!(colour));
            }
        }
        legend(&mut c)?;

        let caption = if held.is_empty() {
            format!(
                "Gate (1_box): {} rising, {} falling edges (dashed)",
                rising.len(),
                falling.len()
            )
        } else {
            format!(
                "Gate (1_box): {} rising, {} falling edges (dashed); carton held (shaded)",
                rising.len(),
                falling.len()
            )
        };
        let mut c = panel(
            &panels[2],
            &Axes {
                caption: &caption,
                x: x.clone(),
                y: -0.1..1.2,
                x_desc: "t [s]",
                y_desc: "gate",
            },
        )?;
        if !held.is_empty() {
            shade_spans(&mut c, &held, -0.1..1.2, green, Some("carton held (truth)"))?;
        }
        // A step line: each level holds until the next frame.
        let mut steps = Vec::with_capacity(rows.len() * 2);
        for (i, r) in rows.iter().enumerate() {
            let level = f64::from(u8::from(r.decision.gate() == v1::GateLevel::On));
            steps.push((t(r), level));
            if let Some(next) = rows.get(i + 1) {
                steps.push((t(next), level));
            }
        }
        c.draw_series(LineSeries::new(steps, blue.stroke_width(2)))?
            .label("gate")
            .legend(legend_line(blue));
        markers(&mut c, &all_edges, -0.1..1.2)?;
        legend(&mut c)?;
        Ok(())
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(i: u64, on: bool, edge: v1::Edge) -> TimelineRow {
        let mut d = v1::FrameDecision {
            frame_index: i,
            timestamp_s: i as f64 * 0.04,
            chi_plus: on,
            r_on: if on { 0.75 } else { 0.0 },
            gaze_x_px: Some(10.5),
            gaze_y_px: Some(20.25),
            latency_ms: 12.5,
            ..Default::default()
        };
        d.set_gate(if on {
            v1::GateLevel::On
        } else {
            v1::GateLevel::Off
        });
        d.set_edge(edge);
        d.set_gaze_status(v1::GazeStatus::Valid);
        TimelineRow {
            source: format!("frames/frame_{i:06}.jpg"),
            decision: d,
        }
    }

    #[test]
    fn a_written_timeline_reads_back_and_a_bad_row_names_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let timeline = Timeline {
            layout: gazegate_recording::Layout::DatasetRecord,
            params: v1::GateParams::default(),
            pace: Default::default(),
            rows: vec![
                row(0, false, v1::Edge::None),
                row(1, true, v1::Edge::Rising),
                row(2, false, v1::Edge::Falling),
            ],
            gaze_sent: (6, 0),
        };
        let p = dir.path().join("t.csv");
        write_csv(&timeline, &p).unwrap();
        let back = read_csv(&p, timeline.layout).unwrap();
        assert_eq!(back.rows.len(), 3);
        for (a, b) in timeline.rows.iter().zip(&back.rows) {
            assert_eq!(a.source, b.source);
            let (a, b) = (&a.decision, &b.decision);
            assert_eq!(
                (a.frame_index, a.gate(), a.edge(), a.chi_plus),
                (b.frame_index, b.gate(), b.edge(), b.chi_plus)
            );
            assert!((a.timestamp_s - b.timestamp_s).abs() < 1e-4 && a.gaze_x_px == b.gaze_x_px);
            assert_eq!(a.gaze_status(), b.gaze_status());
        }
        write_png(
            &back,
            "read back",
            &[Hold {
                grasp_s: 0.02,
                release_s: 0.06,
            }],
            &dir.path().join("t.png"),
        )
        .unwrap();
        let text = std::fs::read_to_string(&p)
            .unwrap()
            .replacen(",1,rising,", ",on,rising,", 1);
        std::fs::write(&p, text).unwrap();
        let err = read_csv(&p, timeline.layout).unwrap_err().to_string();
        assert!(err.contains("t.csv:3:") && err.contains("`gate`"), "{err}");
        std::fs::write(&p, "frame,gate\n0,0\n").unwrap();
        let err = read_csv(&p, timeline.layout).unwrap_err().to_string();
        assert!(
            err.contains("t.csv:1:") && err.contains("timestamp_s"),
            "{err}"
        );
    }
}
