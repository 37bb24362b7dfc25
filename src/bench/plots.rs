//! The report's plots (PNG and SVG, drawn with plotters): mIoU over frames
//! and over compute time (the seed's Fig. 5), noise sweeps (Fig. 6) and
//! noise heat maps (Fig. 7). Text is drawn with an embedded DejaVu Sans
//! (Bitstream Vera licence, `font/LICENSE-DejaVu.txt`), so no system font
//! is needed.

use std::path::Path;
use std::sync::Once;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;

use super::calibration::{CalibrationEce, Reliability};
use super::results::{CurveMean, MethodResult, Methods, NoiseStudy, Results};
use super::runner::{CurvePoint, SceneResult};
use crate::error::{Error, Result};
use crate::io::{png, preview, write_atomic};
use crate::render::sensor_profile::ProfilePoint;

static FONT: &[u8] = include_bytes!("font/DejaVuSans.ttf");
const SIZE: (u32, u32) = (960, 600);

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the embedded font parses"));
    });
}

type Curve = fn(&SceneResult) -> &[CurvePoint];

/// How a method is drawn: every method keeps its colour, a dash pattern, a
/// marker and a width of its own, and wider lines are drawn first, so where
/// two methods' curves coincide the thinner one lies visibly on the wider.
#[derive(Clone, Copy)]
struct Style {
    color: RGBColor,
    width: u32,
    /// Dash and gap lengths (pixels); None: solid.
    dash: Option<(u32, u32)>,
    marker: Marker,
}

#[derive(Clone, Copy)]
enum Marker {
    Circle,
    Triangle,
    Square,
    Cross,
}

const VIEW_STYLE: Style = Style {
    color: RGBColor(31, 119, 180),
    width: 6,
    dash: None,
    marker: Marker::Circle,
};
const WINDOW_STYLE: Style = Style {
    color: RGBColor(214, 39, 40),
    width: 4,
    dash: Some((16, 8)),
    marker: Marker::Triangle,
};
const TILED_STYLE: Style = Style {
    color: RGBColor(255, 127, 14),
    width: 3,
    dash: Some((4, 6)),
    marker: Marker::Square,
};
const HYBRID_STYLE: Style = Style {
    color: RGBColor(44, 160, 44),
    width: 2,
    dash: Some((10, 4)),
    marker: Marker::Cross,
};

const ORACLE_STYLE: Style = Style {
    color: RGBColor(90, 90, 90),
    width: 1,
    dash: Some((3, 4)),
    marker: Marker::Circle,
};

/// A method's result among a pair's methods.
type Pick = fn(&Methods) -> Option<&MethodResult>;

/// A method of the plots: name, style, per-scene curve, result over the
/// top level's pairs, and how to find it among one pair's methods.
type PlotMethod<'r> = (&'static str, Style, Curve, &'r MethodResult, Pick);

/// The methods in plot order (widest line first).
fn methods(r: &Results) -> Vec<PlotMethod<'_>> {
    let m = &r.methods;
    let mut v: Vec<PlotMethod> = vec![
        ("view-based", VIEW_STYLE, |s| &s.view, &m.view, |m| Some(&m.view)),
        (
            "map-based (window)",
            WINDOW_STYLE,
            |s| &s.map_window,
            &m.map_window,
            |m| Some(&m.map_window),
        ),
    ];
    if let Some(t) = &m.map_tiled {
        v.push((
            "map-based (tiled)",
            TILED_STYLE,
            |s| &s.map_tiled,
            t,
            |m| m.map_tiled.as_ref(),
        ));
    }
    v.push(("hybrid", HYBRID_STYLE, |s| &s.hybrid, &m.hybrid, |m| Some(&m.hybrid)));
    if let Some(o) = &m.oracle {
        v.push((
            "oracle (upper bound)",
            ORACLE_STYLE,
            |s| &s.oracle,
            o,
            |m| m.oracle.as_ref(),
        ));
    }
    v
}

/// The spread of the top level's pairs (training seeds) around their mean
/// curve: per frame count the lowest and the highest pair mean (empty with
/// one pair).
fn seed_band(r: &Results, pick: Pick) -> Vec<(f64, f64, f64)> {
    if r.methods_over.len() < 2 {
        return Vec::new();
    }
    let curves: Vec<&[CurveMean]> = r
        .model_pairs
        .iter()
        .filter(|p| r.methods_over.contains(&p.info.name))
        .filter_map(|p| pick(&p.methods).map(|m| &m.curve[..]))
        .collect();
    spread(&curves)
}

/// Per frame count of the first curve that every curve has: the frame
/// count, the lowest and the highest mean.
fn spread(curves: &[&[CurveMean]]) -> Vec<(f64, f64, f64)> {
    let Some(first) = curves.first() else {
        return Vec::new();
    };
    first
        .iter()
        .filter_map(|point| {
            let at: Vec<f64> = curves
                .iter()
                .filter_map(|c| c.iter().find(|q| q.frames == point.frames).map(|q| q.mean))
                .collect();
            (at.len() == curves.len()).then(|| {
                let lo = at.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = at.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (f64::from(point.frames), lo, hi)
            })
        })
        .collect()
}

/// Draws `points` as a line in `style`, with its marker on every
/// `marker_every`-th point (from `marker_offset`, so methods sharing points
/// do not hide each other's markers), labelled `name` in the legend.
fn styled_line<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    points: &[(f64, f64)],
    style: Style,
    name: &str,
    (marker_every, marker_offset): (usize, usize),
) -> std::result::Result<(), String> {
    let line = style.color.stroke_width(style.width);
    let anno = match style.dash {
        None => chart.draw_series(LineSeries::new(points.iter().copied(), line)),
        Some((dash, gap)) => chart.draw_series(DashedLineSeries::new(points.iter().copied(), dash, gap, line)),
    }
    .map_err(s)?;
    // The legend repeats the line's dashes (three segments over 24 px;
    // a solid line is one) and its marker at the middle.
    let seg = match style.dash {
        None => [(0, 24), (24, 24), (24, 24)],
        Some((d, g)) => {
            let (d, g) = ((d as i32).min(7), (g as i32).min(4));
            [
                (0, d),
                (d + g, 2 * d + g),
                ((2 * (d + g)).min(24), (3 * d + 2 * g).min(24)),
            ]
        }
    };
    let (line_style, filled) = (style.color.stroke_width(style.width), style.color.filled());
    let size = 4 + style.width as i32 / 2;
    let path = move |i: usize| PathElement::new(vec![(seg[i].0, 0), (seg[i].1, 0)], line_style);
    let lines = move |p: (i32, i32)| EmptyElement::at(p) + path(0) + path(1) + path(2);
    let anno = anno.label(name);
    match style.marker {
        Marker::Circle => anno.legend(move |p| lines(p) + Circle::new((12, 0), size, filled)),
        Marker::Triangle => anno.legend(move |p| lines(p) + TriangleMarker::new((12, 0), size + 1, filled)),
        Marker::Square => {
            anno.legend(move |p| lines(p) + Rectangle::new([(12 - size, -size), (12 + size, size)], filled))
        }
        Marker::Cross => anno.legend(move |p| lines(p) + Cross::new((12, 0), size + 1, style.color.stroke_width(2))),
    };
    let marked: Vec<(f64, f64)> = points
        .iter()
        .enumerate()
        .filter(|(i, _)| points.len() == 1 || i % marker_every.max(1) == marker_offset % marker_every.max(1))
        .map(|(_, p)| *p)
        .collect();
    match style.marker {
        Marker::Circle => chart.draw_series(marked.iter().map(|&p| Circle::new(p, size, filled))),
        Marker::Triangle => chart.draw_series(marked.iter().map(|&p| TriangleMarker::new(p, size + 1, filled))),
        Marker::Square => chart.draw_series(
            marked
                .iter()
                .map(|&p| EmptyElement::at(p) + Rectangle::new([(-size, -size), (size, size)], filled)),
        ),
        Marker::Cross => chart.draw_series(
            marked
                .iter()
                .map(|&p| Cross::new(p, size + 1, style.color.stroke_width(2))),
        ),
    }
    .map_err(s)?;
    Ok(())
}

fn err<E: std::fmt::Debug>(what: &str) -> impl Fn(E) -> Error + '_ {
    move |e| Error::Usage(format!("drawing {what}: {e:?}"))
}

fn write_png(dir: &Path, name: &str, buf: &[u8]) -> Result<()> {
    let rgb: Vec<[u8; 3]> = buf.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let bytes = png::encode_rgb8(SIZE.0, SIZE.1, &rgb).map_err(Error::Usage)?;
    Ok(write_atomic(&dir.join(format!("{name}.png")), &bytes)?)
}

/// Draws `$body` (using the drawing area `$root`) into `$dir/$name.svg` and `.png`.
macro_rules! plot_both {
    ($dir:expr, $name:expr, |$root:ident| $body:expr) => {{
        register_font();
        let mut svg = String::new();
        {
            let $root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
            $body.map_err(err($name))?;
            $root.present().map_err(err($name))?;
        }
        write_atomic(&$dir.join(format!("{}.svg", $name)), svg.as_bytes())?;
        let mut buf = vec![0u8; (SIZE.0 * SIZE.1 * 3) as usize];
        {
            let $root = BitMapBackend::with_buffer(&mut buf, SIZE).into_drawing_area();
            $body.map_err(err($name))?;
            $root.present().map_err(err($name))?;
        }
        write_png($dir, $name, &buf)?;
    }};
}

fn s<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// The series legend, boxed, at `position`.
fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> std::result::Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(s)
}

/// mIoU against frames (`by_time` false) or compute seconds: each scene
/// thin, the mean bold, its interval shaded (frames only).
fn curves<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &Results,
    scenes: &[SceneResult],
    by_time: bool,
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let ms = methods(r);
    let x_of = |p: &CurvePoint| if by_time { p.compute_s } else { f64::from(p.frames) };
    let xmax = scenes
        .iter()
        .flat_map(|sc| ms.iter().flat_map(move |m| (m.2)(sc).iter().map(x_of)))
        .fold(1e-9, f64::max);
    let (caption, xdesc) = if by_time {
        (
            "mIoU over compute time (reconstruction + labelling + fusion)",
            "compute time (s)",
        )
    } else if r.methods_over.len() > 1 {
        (
            "mIoU over frames fused: mean of the matched pairs, dark band their spread, light band 95 % CI",
            "frames",
        )
    } else {
        ("mIoU over frames fused", "frames")
    };
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(0f64..xmax * 1.02, 0f64..1f64)
        .map_err(s)?;
    chart
        .configure_mesh()
        .x_desc(xdesc)
        .y_desc("mIoU (all vertices)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(s)?;
    // Scenes and intervals first, then the means (widest first), so no
    // band or scene line covers a mean.
    // One pair: its scenes, thin. Several: the first pair's scenes would
    // stand for none of them, so the pairs' spread is drawn instead.
    let scenes = if r.methods_over.len() > 1 { &[][..] } else { scenes };
    for (_, style, curve, method, pick) in &ms {
        let color = style.color;
        let spread = if by_time { Vec::new() } else { seed_band(r, *pick) };
        if spread.len() > 1 {
            let mut band: Vec<(f64, f64)> = spread.iter().map(|p| (p.0, p.2)).collect();
            band.extend(spread.iter().rev().map(|p| (p.0, p.1)));
            chart
                .draw_series(std::iter::once(Polygon::new(band, color.mix(0.3))))
                .map_err(s)?;
        }
        for sc in scenes {
            chart
                .draw_series(LineSeries::new(
                    curve(sc).iter().map(|p| (x_of(p), p.score.miou_all)),
                    color.mix(0.3).stroke_width(1),
                ))
                .map_err(s)?;
        }
        if !by_time && method.curve.len() > 1 {
            let mut band: Vec<(f64, f64)> = method.curve.iter().map(|p| (f64::from(p.frames), p.ci[1])).collect();
            band.extend(method.curve.iter().rev().map(|p| (f64::from(p.frames), p.ci[0])));
            chart
                .draw_series(std::iter::once(Polygon::new(band, color.mix(0.12))))
                .map_err(s)?;
        }
    }
    for (i, (name, style, _, method, _)) in ms.iter().enumerate() {
        // Over time, only where every scene of the curve is scored: a mean
        // time over a changing set of scenes would zigzag.
        let full = method.curve.iter().map(|p| p.n).max().unwrap_or(0);
        let mean: Vec<(f64, f64)> = method
            .curve
            .iter()
            .filter(|p| !by_time || p.n == full)
            .map(|p| (if by_time { p.compute_s } else { f64::from(p.frames) }, p.mean))
            .collect();
        // About eight markers a line, staggered between the methods.
        let every = mean.len().div_ceil(8).max(1);
        styled_line(&mut chart, &mean, *style, name, (every, i * every / ms.len()))?;
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight)
}

/// Final mIoU per method against one noise kind's level (the other at 0).
fn sweep<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    noise: &NoiseStudy,
    pose: bool,
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let levels = if pose {
        &noise.pose_noise_t_m
    } else {
        &noise.depth_noise_m
    };
    let xmax = levels.last().copied().unwrap_or(1.0).max(1e-6) * 1e3;
    let mut chart = ChartBuilder::on(root)
        .caption(
            if pose {
                "Pose noise (depth exact)"
            } else {
                "Depth noise (poses exact)"
            },
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(0f64..xmax * 1.05, 0f64..1f64)
        .map_err(s)?;
    let xdesc = if pose {
        format!(
            "translation sigma per axis (mm); rotation {} deg per m",
            noise.pose_rotation_deg_per_m
        )
    } else {
        "depth sigma per pixel (mm)".to_string()
    };
    chart
        .configure_mesh()
        .x_desc(xdesc)
        .y_desc("final mIoU")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(s)?;
    let cells: Vec<_> = noise
        .cells
        .iter()
        .filter(|c| if pose { c.depth_m == 0.0 } else { c.pose_t_m == 0.0 })
        .collect();
    type Pick = fn(&super::results::NoiseCell) -> &super::stats::Estimate;
    let series: [(&str, Style, Pick); 3] = [
        ("view-based", VIEW_STYLE, |c| &c.view),
        ("map-based (window)", WINDOW_STYLE, |c| &c.map_window),
        ("hybrid", HYBRID_STYLE, |c| &c.hybrid),
    ];
    let x = |c: &super::results::NoiseCell| 1e3 * if pose { c.pose_t_m } else { c.depth_m };
    for (_, style, pick) in series {
        let mut band: Vec<(f64, f64)> = cells.iter().map(|c| (x(c), pick(c).ci[1])).collect();
        band.extend(cells.iter().rev().map(|c| (x(c), pick(c).ci[0])));
        chart
            .draw_series(std::iter::once(Polygon::new(band, style.color.mix(0.12))))
            .map_err(s)?;
    }
    for (name, style, pick) in series {
        let pts: Vec<(f64, f64)> = cells.iter().map(|c| (x(c), pick(c).mean)).collect();
        styled_line(&mut chart, &pts, style, name, (1, 0))?;
    }
    legend(&mut chart, SeriesLabelPosition::LowerLeft)
}

/// One method's final mIoU over the pose x depth grid.
fn heatmap<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    noise: &NoiseStudy,
    title: &str,
    pick: fn(&super::results::NoiseCell) -> f64,
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let (np, nd) = (noise.pose_noise_t_m.len(), noise.depth_noise_m.len());
    let mut chart = ChartBuilder::on(root)
        .caption(format!("{title}: final mIoU (darker is better)"), ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(48)
        .y_label_area_size(70)
        .build_cartesian_2d(0f64..np as f64, 0f64..nd as f64)
        .map_err(s)?;
    // Cells are labelled with their levels (axis ticks would fall between cells).
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .disable_y_axis()
        .x_desc("pose translation sigma per axis (mm), left to right")
        .y_desc("depth sigma (mm), bottom to top")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(s)?;
    for c in &noise.cells {
        let i = noise.pose_noise_t_m.iter().position(|&p| p == c.pose_t_m).unwrap_or(0);
        let j = noise.depth_noise_m.iter().position(|&d| d == c.depth_m).unwrap_or(0);
        let v = pick(c);
        let [r, g, b] = preview::turbo((1.0 - v as f32).clamp(0.0, 1.0));
        let (x0, y0) = (i as f64, j as f64);
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                RGBColor(r, g, b).filled(),
            )))
            .map_err(s)?;
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{v:.3}"),
                (x0 + 0.4, y0 + 0.6),
                ("sans-serif", 22).into_font().color(&WHITE),
            )))
            .map_err(s)?;
        chart
            .draw_series(std::iter::once(Text::new(
                format!("pose {:.1} mm, depth {:.1} mm", c.pose_t_m * 1e3, c.depth_m * 1e3),
                (x0 + 0.1, y0 + 0.35),
                ("sans-serif", 15).into_font().color(&WHITE),
            )))
            .map_err(s)?;
    }
    Ok(())
}

/// Reliability diagrams, one panel per method: per bin of the top-class
/// probability the share labelled right (bars) and the bin's mean
/// probability against it (dots; on the diagonal a method is calibrated).
fn reliability<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &CalibrationEce,
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let r = &c.reliability;
    let panels: Vec<(&str, Style, &Reliability, Option<f64>)> = [
        ("view-based", VIEW_STYLE, Some(&r.view), c.view),
        ("map-based (window)", WINDOW_STYLE, Some(&r.map_window), c.map_window),
        ("map-based (tiled)", TILED_STYLE, r.map_tiled.as_ref(), c.map_tiled),
        ("hybrid", HYBRID_STYLE, Some(&r.hybrid), c.hybrid),
    ]
    .into_iter()
    .filter_map(|(name, style, bins, ece)| Some((name, style, bins?, ece)))
    .collect();
    let root = root
        .titled(
            "Reliability on the final maps: observed vertices pooled over scenes",
            ("sans-serif", 22),
        )
        .map_err(s)?;
    for (area, (name, style, bins, ece)) in root.split_evenly((2, 2)).iter().zip(panels) {
        let ece = ece.map_or("–".to_string(), |e| format!("{e:.4}"));
        let mut chart = ChartBuilder::on(area)
            .caption(format!("{name}: ECE {ece}"), ("sans-serif", 17))
            .margin(8)
            .x_label_area_size(36)
            .y_label_area_size(48)
            .build_cartesian_2d(0f64..1f64, 0f64..1f64)
            .map_err(s)?;
        chart
            .configure_mesh()
            .x_desc("top-class probability")
            .y_desc("share labelled right")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(s)?;
        let bins = bins.bins();
        chart
            .draw_series(bins.iter().filter_map(|b| {
                let a = b.accuracy?;
                Some(Rectangle::new(
                    [(b.range[0], 0.0), (b.range[1], a)],
                    style.color.mix(0.5).filled(),
                ))
            }))
            .map_err(s)?;
        chart
            .draw_series(LineSeries::new(
                [(0.0, 0.0), (1.0, 1.0)],
                BLACK.mix(0.5).stroke_width(1),
            ))
            .map_err(s)?;
        chart
            .draw_series(
                bins.iter()
                    .filter_map(|b| Some(Circle::new((b.confidence?, b.accuracy?), 4, BLACK.filled()))),
            )
            .map_err(s)?;
    }
    Ok(())
}

/// A contact sheet with its columns titled and its rows named (the
/// bench's figure.png): white margins above and to the left of `sheet`,
/// whose tiles are `columns.len()` wide and `rows.len()` high.
pub fn titled_sheet(sheet: &image::RgbImage, columns: &[&str], rows: &[String]) -> Result<image::RgbImage> {
    register_font();
    let (top, left) = (36u32, 120u32);
    let (w, h) = sheet.dimensions();
    let tile_w = (w / columns.len().max(1) as u32) as i32;
    let tile_h = (h / rows.len().max(1) as u32) as i32;
    let mut out = image::RgbImage::from_pixel(w + left, h + top, image::Rgb([255, 255, 255]));
    image::imageops::replace(&mut out, sheet, i64::from(left), i64::from(top));
    let size = out.dimensions();
    {
        let buf: &mut [u8] = &mut out;
        let root = BitMapBackend::with_buffer(buf, size).into_drawing_area();
        let font = ("sans-serif", 17).into_font().color(&BLACK);
        let (top, left) = (top as i32, left as i32);
        for (i, title) in columns.iter().enumerate() {
            let at = (left + i as i32 * tile_w + 6, 9);
            root.draw(&Text::new(title.to_string(), at, font.clone()))
                .map_err(err("figure titles"))?;
        }
        for (j, name) in rows.iter().enumerate() {
            let at = (8, top + j as i32 * tile_h + tile_h / 2 - 9);
            root.draw(&Text::new(name.clone(), at, font.clone()))
                .map_err(err("figure titles"))?;
        }
        root.present().map_err(err("figure titles"))?;
    }
    Ok(out)
}

/// Writes every plot of the report into `dir`.
pub fn write_plots(dir: &Path, r: &Results, scenes: &[SceneResult]) -> Result<()> {
    plot_both!(dir, "miou_vs_frames", |root| curves(&root, r, scenes, false));
    plot_both!(dir, "miou_vs_time", |root| curves(&root, r, scenes, true));
    if let Some(c) = &r.calibration_ece {
        plot_both!(dir, "reliability", |root| reliability(&root, c));
    }
    if let Some(noise) = &r.noise {
        plot_both!(dir, "noise_pose", |root| sweep(&root, noise, true));
        plot_both!(dir, "noise_depth", |root| sweep(&root, noise, false));
        type Pick = fn(&super::results::NoiseCell) -> f64;
        let maps: [(&str, &str, Pick); 3] = [
            ("noise_heatmap_view", "view-based", |c| c.view.mean),
            ("noise_heatmap_map_window", "map-based", |c| c.map_window.mean),
            ("noise_heatmap_hybrid", "hybrid", |c| c.hybrid.mean),
        ];
        for (file, title, pick) in maps {
            plot_both!(dir, file, |root| heatmap(&root, noise, title, pick));
        }
    }
    Ok(())
}

/// Colours of the profile's incidence angles, in order.
const ANGLE_COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Which quantity of a sensor profile a panel shows.
#[derive(Clone, Copy)]
enum ProfileQuantity {
    Sigma,
    Bias,
    Fill,
}

/// One panel of a sensor profile: a quantity against distance, a line per
/// incidence angle (the matte target solid; the dark one thin for the fill
/// rate), the published figure in black.
fn profile_panel<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    p: &SensorProfilePlot,
    quantity: ProfileQuantity,
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let value = |pt: &ProfilePoint| match quantity {
        ProfileQuantity::Sigma => 1e3 * pt.axial_sigma_m,
        ProfileQuantity::Bias => 1e3 * pt.bias_m,
        ProfileQuantity::Fill => pt.fill_rate,
    };
    let distances: Vec<f64> = p.points.iter().map(|pt| pt.distance_m).collect();
    let xmax = distances.iter().copied().fold(0.0, f64::max) * 1.05;
    let published: Vec<(f64, f64)> = match quantity {
        ProfileQuantity::Sigma => p.published_sigma_mm.clone(),
        ProfileQuantity::Bias => p.published_bias_mm.clone(),
        ProfileQuantity::Fill => Vec::new(),
    };
    let finite = p
        .points
        .iter()
        .map(value)
        .chain(published.iter().map(|q| q.1))
        .filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((0.0f64, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let yrange = match quantity {
        ProfileQuantity::Fill => 0.0..1.05,
        ProfileQuantity::Sigma => 0.0..(hi * 1.1).max(1e-3),
        ProfileQuantity::Bias => (lo * 1.1).min(-1e-3)..(hi * 1.1).max(1e-3),
    };
    let (title, ydesc) = match quantity {
        ProfileQuantity::Sigma => ("axial sigma (residuals to the plane)", "sigma (mm)"),
        ProfileQuantity::Bias => ("bias (measured - exact depth)", "bias (mm)"),
        ProfileQuantity::Fill => ("fill rate (valid pixels)", "share of pixels"),
    };
    let mut chart = ChartBuilder::on(root)
        .caption(format!("{}: {title}", p.sensor), ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0f64..xmax, yrange)
        .map_err(s)?;
    chart
        .configure_mesh()
        .x_desc("distance of the target (m)")
        .y_desc(ydesc)
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(s)?;
    for (i, angle) in p.angles_deg.iter().enumerate() {
        let colour = ANGLE_COLOURS[i % ANGLE_COLOURS.len()];
        for (target, width) in [("matte_grey", 3), ("dark", 1)] {
            if target == "dark" && !matches!(quantity, ProfileQuantity::Fill) {
                continue;
            }
            let line: Vec<(f64, f64)> = p
                .points
                .iter()
                .filter(|pt| pt.target == target && pt.incidence_deg == *angle)
                .map(|pt| (pt.distance_m, value(pt)))
                .filter(|q| q.1.is_finite())
                .collect();
            let series = chart
                .draw_series(LineSeries::new(line.clone(), colour.stroke_width(width)))
                .map_err(s)?;
            if width == 3 {
                series
                    .label(format!("{angle:.0} deg"))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3)));
            }
            chart
                .draw_series(line.iter().map(|&q| Circle::new(q, 3, colour.filled())))
                .map_err(s)?;
        }
    }
    if !published.is_empty() {
        chart
            .draw_series(LineSeries::new(published, BLACK.stroke_width(2)))
            .map_err(s)?
            .label(p.published_label.clone())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], BLACK.stroke_width(2)));
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft)
}

/// What the sensor-profile plots draw: the measured points and the
/// published figure (distance in metres, millimetres).
pub struct SensorProfilePlot {
    /// The sensor's name.
    pub sensor: String,
    /// The profile's angles (degrees), one line each.
    pub angles_deg: Vec<f64>,
    /// The measurements.
    pub points: Vec<ProfilePoint>,
    /// The published axial figure against distance (mm), if any.
    pub published_sigma_mm: Vec<(f64, f64)>,
    /// The published bias bound (mm; drawn as its upper edge), if any.
    pub published_bias_mm: Vec<(f64, f64)>,
    /// The published figure's legend entry.
    pub published_label: String,
}

/// `sigma.{png,svg}`, `bias.{png,svg}` and `fill_rate.{png,svg}` in `dir`.
pub fn write_sensor_profile_plots(dir: &Path, p: &SensorProfilePlot) -> Result<()> {
    plot_both!(dir, "sigma", |root| profile_panel(&root, p, ProfileQuantity::Sigma));
    plot_both!(dir, "bias", |root| profile_panel(&root, p, ProfileQuantity::Bias));
    plot_both!(dir, "fill_rate", |root| profile_panel(&root, p, ProfileQuantity::Fill));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sheet lies unchanged at the margins' corner; every column has
    /// its title drawn above it and every row its name to its left.
    /// The seed band spans the pairs' means at the frame counts all share.
    #[test]
    fn the_seed_band_spans_the_pair_means() {
        let point = |frames: u32, mean: f64| CurveMean {
            frames,
            mean,
            ci: [mean, mean],
            n: 1,
            compute_s: 0.0,
        };
        let a = [point(10, 0.5), point(20, 0.7), point(30, 0.9)];
        let b = [point(20, 0.6), point(30, 0.95)];
        let c = [point(20, 0.8), point(30, 0.85)];
        assert_eq!(
            spread(&[&a[..], &b[..], &c[..]]),
            [(20.0, 0.6, 0.8), (30.0, 0.85, 0.95)]
        );
        assert!(spread(&[]).is_empty());
    }

    #[test]
    fn titled_sheets_name_every_column_and_row() {
        let sheet = image::RgbImage::from_pixel(3 * 64, 2 * 48, image::Rgb([24, 24, 24]));
        let rows = vec!["100 frames".to_string(), "300 frames".to_string()];
        let out = titled_sheet(&sheet, &["a", "bb", "ccc"], &rows).unwrap();
        assert_eq!(out.dimensions(), (120 + 3 * 64, 36 + 2 * 48));
        assert_eq!(*out.get_pixel(120, 36), image::Rgb([24, 24, 24]));
        assert_eq!(*out.get_pixel(119, 35), image::Rgb([255, 255, 255]));
        let inked =
            |x0: u32, x1: u32, y0: u32, y1: u32| (x0..x1).any(|x| (y0..y1).any(|y| out.get_pixel(x, y).0[0] < 128));
        for i in 0..3 {
            assert!(
                inked(120 + i * 64, 120 + (i + 1) * 64, 0, 36),
                "column {i} has no title"
            );
        }
        for j in 0..2 {
            assert!(inked(0, 120, 36 + j * 48, 36 + (j + 1) * 48), "row {j} has no name");
        }
    }
}
