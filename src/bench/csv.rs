//! The CSV files beside results.json: one per curve and table.

use std::path::Path;

use super::results::{IntervalOver, Results};
use crate::classes::CLASS_NAMES;
use crate::error::Result;
use crate::io::write_atomic;

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x}"))
}

/// A text field of a CSV row, quoted as RFC 4180 asks when it holds a
/// comma, a quote or a line break (step names such as "map labelling,
/// tiled" do).
fn csv_text(s: &str) -> std::borrow::Cow<'_, str> {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\"")).into()
    } else {
        s.into()
    }
}

fn write_csv(path: &Path, header: &str, rows: impl IntoIterator<Item = String>) -> Result<()> {
    let mut text = String::from(header);
    text.push('\n');
    for r in rows {
        text.push_str(&r);
        text.push('\n');
    }
    Ok(write_atomic(path, text.as_bytes())?)
}

/// One CSV per curve and table into `dir`.
pub fn write_csvs(dir: &Path, r: &Results) -> Result<()> {
    let m = &r.methods;
    let mut curves = vec![("view", &m.view), ("map_window", &m.map_window), ("hybrid", &m.hybrid)];
    if let Some(t) = &m.map_tiled {
        curves.push(("map_tiled", t));
    }
    if let Some(o) = &m.oracle {
        curves.push(("oracle", o));
    }
    for (name, method) in curves.iter().copied() {
        write_csv(
            &dir.join(format!("curve_{name}.csv")),
            "frames,mean_miou,ci_lo,ci_hi,n,compute_s",
            method.curve.iter().map(|p| {
                format!(
                    "{},{},{},{},{},{}",
                    p.frames, p.mean, p.ci[0], p.ci[1], p.n, p.compute_s
                )
            }),
        )?;
    }
    write_csv(
        &dir.join("final.csv"),
        "method,final_miou,ci_lo,ci_hi,pooled_miou,observed_miou,interior_miou",
        curves.into_iter().map(|(n, x)| {
            format!(
                "{n},{},{},{},{},{},{}",
                x.final_miou,
                x.final_miou_ci[0],
                x.final_miou_ci[1],
                x.final_miou_pooled,
                x.final_miou_observed.mean,
                x.final_miou_interior.mean
            )
        }),
    )?;
    write_csv(
        &dir.join("scenes.csv"),
        "index,seed,start_frame,final_coverage,view,map_window,map_tiled,hybrid",
        r.scenes.iter().map(|s| {
            format!(
                "{},{},{},{},{},{},{},{}",
                s.index,
                s.seed,
                s.start_frame.map_or(String::new(), |f| f.to_string()),
                s.final_coverage,
                s.view,
                s.map_window,
                opt(s.map_tiled),
                s.hybrid
            )
        }),
    )?;
    write_csv(
        &dir.join("differences.csv"),
        "difference,mean,ci_lo,ci_hi,n,interval_over",
        r.differences.iter().map(|d| {
            let over = match d.interval_over {
                IntervalOver::Scenes => "scenes",
                IntervalOver::SeedsAndScenes => "seeds_and_scenes",
            };
            format!(
                "{},{},{},{},{},{over}",
                d.name, d.estimate.mean, d.estimate.ci[0], d.estimate.ci[1], d.estimate.n
            )
        }),
    )?;
    write_csv(
        &dir.join("table_i.csv"),
        &format!(
            "network,miou,{},seed_miou,{}",
            CLASS_NAMES.join(","),
            CLASS_NAMES.map(|c| format!("seed_{c}")).join(",")
        ),
        r.table_i.iter().map(|t| {
            format!(
                "{},{},{},{}",
                csv_text(&t.network),
                t.miou,
                t.iou.map(opt).join(","),
                t.seed.map(|x| x.to_string()).join(",")
            )
        }),
    )?;
    write_csv(
        &dir.join("table_ii.csv"),
        "step,median_ms,p90_ms,samples,seed_ms",
        r.table_ii.per_frame.iter().chain(&r.table_ii.map_labelling).map(|t| {
            format!(
                "{},{},{},{},{}",
                csv_text(&t.name),
                opt(t.median_ms),
                opt(t.p90_ms),
                t.samples,
                opt(t.seed_ms)
            )
        }),
    )?;
    write_csv(
        &dir.join("alpha.csv"),
        "alpha_per_m,miou_all,ci_lo,ci_hi,miou_observed,n",
        r.alpha.iter().map(|a| {
            format!(
                "{},{},{},{},{},{}",
                a.alpha, a.miou_all.mean, a.miou_all.ci[0], a.miou_all.ci[1], a.miou_observed.mean, a.miou_all.n
            )
        }),
    )?;
    write_csv(
        &dir.join("hybrid_admitted.csv"),
        "frames,mean_admitted_fraction,ci_lo,ci_hi,n",
        r.hybrid_admitted
            .iter()
            .map(|p| format!("{},{},{},{},{}", p.frames, p.mean, p.ci[0], p.ci[1], p.n)),
    )?;
    if let Some(n) = &r.noise {
        write_csv(
            &dir.join("noise.csv"),
            "pose_t_m,pose_r_deg,depth_m,view,view_lo,view_hi,map_window,map_lo,map_hi,hybrid,hybrid_lo,hybrid_hi,n",
            n.cells.iter().map(|c| {
                format!(
                    "{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    c.pose_t_m,
                    c.pose_r_deg,
                    c.depth_m,
                    c.view.mean,
                    c.view.ci[0],
                    c.view.ci[1],
                    c.map_window.mean,
                    c.map_window.ci[0],
                    c.map_window.ci[1],
                    c.hybrid.mean,
                    c.hybrid.ci[0],
                    c.hybrid.ci[1],
                    c.view.n
                )
            }),
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn csv_text_quotes_as_rfc_4180_asks() {
        assert_eq!(super::csv_text("rendering"), "rendering");
        assert_eq!(super::csv_text("map labelling, tiled"), "\"map labelling, tiled\"");
        assert_eq!(super::csv_text("a \"b\""), "\"a \"\"b\"\"\"");
        assert_eq!(super::csv_text("two\nlines"), "\"two\nlines\"");
    }
}
