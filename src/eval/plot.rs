//! The paper's success-vs-inclusion figure, as SVG and PNG (plotters): success rate of the
//! filter-(a) pairs of each inclusion level against the level's mean inclusion ratio, one line
//! per system, with the paper's GPT-4o full system (Property-RAG) at the centres of its three
//! ranges for reference. Axes, units, title and legend make it readable without the table.
//!
//! Both formats are drawn by one function over plotters' backends. Text is measured (and, for
//! the PNG, rasterized) with an embedded DejaVu Sans, so the figure is the same on a machine
//! without fonts; the SVG names `sans-serif` and leaves the face to the viewer.

use crate::eval::record::System;
use crate::eval::summary::Summary;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::sync::Once;

/// The figure's size in SVG pixels; the PNG is drawn at [`PNG_SCALE`] times this.
pub const WIDTH: u32 = 860;
pub const HEIGHT: u32 = 540;
/// The PNG's pixels per SVG pixel: sharp on high-density screens and in print.
pub const PNG_SCALE: u32 = 2;

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(110, 110, 110),
];

/// The colour of `system`'s line in the figure.
pub fn color(system: System) -> RGBColor {
    let i = System::ALL.iter().position(|s| *s == system).unwrap_or(5);
    COLORS[i]
}

/// plotters' `ab_glyph` text needs its faces registered before the first text is measured.
fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType file shipped by the `dejavu` crate; a failure here
        // would show as a plotting error ("font unavailable") on the first caption.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// The figure of `summary` as an SVG document.
pub fn success_svg(summary: &Summary) -> Result<String, String> {
    register_font();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        draw(&root, summary, 1)?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// The figure of `summary` as a PNG file (8-bit RGB, [`PNG_SCALE`] times the SVG's size).
pub fn success_png(summary: &Summary) -> Result<Vec<u8>, String> {
    register_font();
    let (w, h) = (WIDTH * PNG_SCALE, HEIGHT * PNG_SCALE);
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        draw(&root, summary, PNG_SCALE)?;
        root.present().map_err(|e| e.to_string())?;
    }
    let mut file = Vec::new();
    let mut encoder = png::Encoder::new(&mut file, w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Best);
    let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
    writer
        .write_image_data(&pixels)
        .map_err(|e| e.to_string())?;
    writer.finish().map_err(|e| e.to_string())?;
    Ok(file)
}

/// The width of the legend column right of the plot, in SVG pixels.
const LEGEND_WIDTH: u32 = 250;

/// One legend entry: a system's line and dot, or the paper's cross.
enum Mark {
    Line(RGBColor),
    Cross,
}

/// Draws the figure on `root`, every length multiplied by `scale`. The legend has its own
/// column, so it never hides a point; the points of a curve are joined in order of inclusion
/// ratio (the levels' mean ratios over the filtered pairs need not follow the levels' order).
fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    summary: &Summary,
    scale: u32,
) -> Result<(), String> {
    let px = |v: u32| v * scale;
    let spx = |v: u32| (v * scale) as i32;
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let title = format!(
        "Transfer success vs inclusion ratio — {} (filter (a))",
        summary.run.model_title()
    );
    let below_title = root
        .margin(px(10), 0, 0, 0)
        .titled(&title, ("sans-serif", px(20)))
        .map_err(|e| e.to_string())?;
    let (plot_area, legend_area) = below_title.split_horizontally(px(WIDTH - LEGEND_WIDTH));
    let mut chart = ChartBuilder::on(&plot_area)
        .margin(px(18))
        .x_label_area_size(px(50))
        .y_label_area_size(px(60))
        .build_cartesian_2d(0f64..1f64, 0f64..100f64)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("inclusion ratio (share of S's objects present in the target)")
        .y_desc("success (% of filtered pairs)")
        .label_style(("sans-serif", px(12)))
        .axis_desc_style(("sans-serif", px(13)))
        .x_labels(6)
        .y_labels(6)
        .draw()
        .map_err(|e| e.to_string())?;
    let mut legend: Vec<(String, Mark)> = Vec::new();
    let mut drawn: Vec<Vec<(f64, f64)>> = Vec::new();
    for curve in &summary.curves {
        let mut points: Vec<(f64, f64)> = curve
            .points
            .iter()
            .filter_map(|p| p.rate.percent().map(|y| (p.inclusion, y)))
            .collect();
        if points.is_empty() {
            continue;
        }
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        let c = color(curve.system);
        chart
            .draw_series(LineSeries::new(points.clone(), c.stroke_width(px(2))))
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(points.iter().map(|p| Circle::new(*p, px(4), c.filled())))
            .map_err(|e| e.to_string())?;
        legend.push((curve.system.label().to_string(), Mark::Line(c)));
        drawn.push(points);
    }
    let overlap = drawn
        .iter()
        .enumerate()
        .any(|(i, a)| drawn[i + 1..].contains(a));
    if let Some(paper) = summary
        .paper
        .iter()
        .find(|p| p.system == System::PropertyRag)
    {
        let centres = [1.0 / 6.0, 0.5, 5.0 / 6.0];
        let points: Vec<(f64, f64)> = centres.iter().copied().zip(paper.ranges).collect();
        let cross = BLACK.stroke_width(px(2));
        chart
            .draw_series(points.iter().map(|p| Cross::new(*p, px(6), cross)))
            .map_err(|e| e.to_string())?;
        legend.push((
            "GPT-4o Property (RAG), paper,\nat the centre of each range".to_string(),
            Mark::Cross,
        ));
    }
    // The legend column: a mark and a label per entry, from the plot's top edge down.
    let font = ("sans-serif", px(12)).into_font();
    let (x0, mut y) = (spx(4), spx(18 + 6));
    for (label, mark) in &legend {
        let mid = (x0 + spx(11), y + spx(7));
        match mark {
            Mark::Line(c) => {
                legend_area
                    .draw(&PathElement::new(
                        vec![(x0, mid.1), (x0 + spx(22), mid.1)],
                        c.stroke_width(px(2)),
                    ))
                    .map_err(|e| e.to_string())?;
                legend_area
                    .draw(&Circle::new(mid, px(4), c.filled()))
                    .map_err(|e| e.to_string())?;
            }
            Mark::Cross => legend_area
                .draw(&Cross::new(mid, px(5), BLACK.stroke_width(px(2))))
                .map_err(|e| e.to_string())?,
        }
        for line in label.split('\n') {
            legend_area
                .draw(&Text::new(
                    line.to_string(),
                    (x0 + spx(30), y),
                    font.clone(),
                ))
                .map_err(|e| e.to_string())?;
            y += spx(17);
        }
        y += spx(5);
    }
    if overlap {
        // Identical curves hide each other; say so rather than let a reader miss a system.
        y += spx(8);
        for line in [
            "Curves that coincide are drawn",
            "over each other (the last listed",
            "on top).",
        ] {
            legend_area
                .draw(&Text::new(line, (x0, y), font.clone()))
                .map_err(|e| e.to_string())?;
            y += spx(17);
        }
    }
    Ok(())
}
