//! Reports of `eval`: a markdown table and SVG success / precision / EAO plots.
use crate::results::{Protocol, SeqResult, TrackerResult};
use anyhow::{anyhow, Context, Result};
use plotters::prelude::*;
use spiketrack::eval::otb;
use spiketrack::eval::robot::RobotAccuracy;
use spiketrack::eval::vot::VotScore;
use std::fmt::Write;
use std::path::Path;

fn f3(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3}")
    } else {
        "-".into()
    }
}

/// A table with one row per sequence and one column per tracker, then a totals row.
fn table(
    s: &mut String,
    all: &[TrackerResult],
    title: &str,
    total: &str,
    cell: &dyn Fn(&SeqResult) -> String,
    mean: &dyn Fn(&TrackerResult) -> String,
) {
    let names: Vec<&str> = all.iter().map(|t| t.name.as_str()).collect();
    let _ = writeln!(s, "{title}\n");
    let _ = writeln!(s, "| sequence | frames | {} |", names.join(" | "));
    let _ = writeln!(s, "|---|---|{}", "---|".repeat(names.len()));
    let Some(first) = all.first() else { return };
    for (k, seq) in first.sequences.iter().enumerate() {
        let cells: Vec<String> = all.iter().map(|t| cell(&t.sequences[k])).collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} |",
            seq.sequence,
            seq.frames,
            cells.join(" | ")
        );
    }
    let cells: Vec<String> = all.iter().map(|t| format!("**{}**", mean(t))).collect();
    let frames: usize = first.sequences.iter().map(|s| s.frames).sum();
    let _ = writeln!(s, "| **{total}** | {frames} | {} |", cells.join(" | "));
}

fn otb_cell(o: Option<&otb::OtbScore>) -> String {
    format!(
        "{} / {}",
        f3(o.map_or(f64::NAN, |o| o.auc)),
        f3(o.map_or(f64::NAN, |o| o.precision_20))
    )
}

fn vot_cell(v: Option<&VotScore>) -> String {
    format!(
        "{} / {}",
        f3(v.map_or(f64::NAN, |v| v.accuracy)),
        v.map_or(0, |v| v.failures)
    )
}

/// Per-sequence and mean scores of every tracker, as markdown.
pub fn markdown(all: &[TrackerResult], p: Protocol) -> String {
    let mut s = String::new();
    match p {
        Protocol::Otb => otb_tables(&mut s, all),
        Protocol::Vot => vot_tables(&mut s, all),
    }
    s
}

fn robot_cell(r: Option<&RobotAccuracy>) -> String {
    r.map_or("-".into(), |r| {
        format!("{} ({}/{}/{})", f3(r.accuracy), r.tp, r.fp, r.fn_)
    })
}

fn otb_tables(s: &mut String, all: &[TrackerResult]) {
    table(
        s,
        all,
        "OTB one-pass evaluation: success AUC / precision@20px (fps)",
        "mean",
        &|r| {
            let fps = if r.fps.is_finite() {
                format!(" ({:.0})", r.fps)
            } else {
                String::new()
            };
            otb_cell(r.otb.as_ref()) + &fps
        },
        &|t| otb_cell(t.otb_mean.as_ref()),
    );
    s.push('\n');
    table(
            s,
            all,
            "The paper's robot accuracy TP / (TP + FP + FN) (TP: IoU >= 0.5; FP: a box on an absent target or IoU < 0.5; FN: no box on a present target): accuracy (TP/FP/FN)",
            "all frames",
            &|r| robot_cell(r.robot.as_ref()),
            &|t| robot_cell(t.robot_total.as_ref()),
        );
}

fn vot_tables(s: &mut String, all: &[TrackerResult]) {
    table(
        s,
        all,
        "VOT supervised experiment (skip 5, burn-in 10): accuracy / failures",
        "all",
        &|r| vot_cell(r.vot.as_ref()),
        &|t| vot_cell(t.vot_mean.as_ref()),
    );
    let _ = writeln!(s, "\n| tracker | accuracy | failures | failures / 100 frames | EAO [100, 356] |\n|---|---|---|---|---|");
    for t in all {
        if let Some(v) = &t.vot_mean {
            let note = if t.eao_complete == Some(false) {
                " (illustrative: sequences shorter than 356 frames)"
            } else {
                ""
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.2} | {}{note} |",
                t.name,
                f3(v.accuracy),
                v.failures,
                v.failures_per_100,
                f3(t.eao.unwrap_or(f64::NAN))
            );
        }
    }
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
];

fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    x_max: f64,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    let root = SVGBackend::new(path, (640, 480)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..x_max, 0f64..1f64)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(|e| err(&e))?;
    for (k, (name, pts)) in series.iter().enumerate() {
        let c = COLOURS[k % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerLeft)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// Writes `success.svg` and `precision.svg` (OTB) or `eao.svg` (VOT) into `dir`.
pub fn plots(all: &[TrackerResult], p: Protocol, dir: &Path, suffix: &str) -> Result<()> {
    match p {
        Protocol::Otb => {
            let succ: Vec<_> = all
                .iter()
                .filter_map(|t| t.otb_mean.as_ref().map(|o| (t, o)))
                .map(|(t, o)| {
                    let pts = (0..otb::SUCCESS_BINS)
                        .map(|i| (otb::success_threshold(i), o.success[i]))
                        .collect();
                    (format!("{} [{:.3}]", t.name, o.auc), pts)
                })
                .collect();
            line_plot(
                &dir.join(format!("success{suffix}.svg")),
                "Success plots of OPE",
                "Overlap threshold",
                "Success rate",
                1.0,
                &succ,
            )
            .context("success plot")?;
            let prec: Vec<_> = all
                .iter()
                .filter_map(|t| t.otb_mean.as_ref().map(|o| (t, o)))
                .map(|(t, o)| {
                    let pts = (0..otb::PRECISION_BINS)
                        .map(|d| (d as f64, o.precision[d]))
                        .collect();
                    (format!("{} [{:.3}]", t.name, o.precision_20), pts)
                })
                .collect();
            line_plot(
                &dir.join(format!("precision{suffix}.svg")),
                "Precision plots of OPE",
                "Location error threshold (px)",
                "Precision",
                50.0,
                &prec,
            )
            .context("precision plot")
        }
        Protocol::Vot => {
            let max = all
                .iter()
                .filter_map(|t| t.eao_curve.as_ref())
                .map(|c| c.len())
                .max()
                .unwrap_or(1);
            let eao: Vec<_> = all
                .iter()
                .filter_map(|t| t.eao_curve.as_ref().map(|c| (t, c)))
                .map(|(t, c)| {
                    let pts = c.iter().enumerate().map(|(l, v)| (l as f64, *v)).collect();
                    (
                        format!("{} [{}]", t.name, f3(t.eao.unwrap_or(f64::NAN))),
                        pts,
                    )
                })
                .collect();
            line_plot(
                &dir.join(format!("eao{suffix}.svg")),
                "Expected average overlap",
                "Sequence length",
                "EAO",
                max.max(2) as f64,
                &eao,
            )
            .context("EAO plot")
        }
    }
}

/// A plain markdown table.
pub fn md_table(headers: &[&str], rows: &[Vec<String>]) -> String {
    let mut s = format!(
        "| {} |\n|{}\n",
        headers.join(" | "),
        "---|".repeat(headers.len())
    );
    for r in rows {
        s += &format!("| {} |\n", r.join(" | "));
    }
    s
}
