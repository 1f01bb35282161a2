//! The replay's outputs: the timeline as CSV (one row per frame) and as a PNG figure (gaze
//! hits, dwell ratios against their thresholds, the gate and its edges over time).

use std::path::Path;

use gazegate_api::v1;
use gazegate_report::chart::{Axes, DrawResult, TAB10, legend, legend_line, markers, panel};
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

/// Draw the timeline figure (1200 x 900 PNG, written atomically).
pub fn write_png(timeline: &Timeline, title: &str, dest: &Path) -> Result<()> {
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

        let caption = "Dwell ratios r_on (mean chi+ over N_on) and r_off (mean chi- over N_off), thresholds dashed";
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
        for (rho, colour, label) in [(p.rho_on, green, "rho_on"), (p.rho_off, orange, "rho_off")] {
            if let Some(rho) = rho {
                c.draw_series(DashedLineSeries::new(
                    [(x.start, rho), (x.end, rho)],
                    8,
                    6,
                    colour.stroke_width(1),
                ))?
                .label(format!("{label} = {rho}"))
                .legend(legend_line(colour));
            }
        }
        legend(&mut c)?;

        let caption = format!(
            "Gate (1_box): {} rising, {} falling edges (dashed)",
            rising.len(),
            falling.len()
        );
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
