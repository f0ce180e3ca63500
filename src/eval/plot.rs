//! The paper's success-vs-inclusion figure as SVG (plotters): success rate of the filter-(a)
//! pairs of each inclusion level against the level's mean inclusion ratio, one line per
//! system, with the paper's GPT-4o full system (Property-RAG) at the centres of its three
//! ranges for reference. Axes, units, title and legend make it readable without the table.

use crate::eval::record::System;
use crate::eval::summary::Summary;
use plotters::prelude::*;

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(110, 110, 110),
];

fn color(system: System) -> RGBColor {
    let i = System::ALL.iter().position(|s| *s == system).unwrap_or(5);
    COLORS[i]
}

/// The figure of `summary` as an SVG document.
pub fn success_svg(summary: &Summary) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (860, 540)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let title = format!(
            "Transfer success vs inclusion ratio — {} (filter (a))",
            summary.run.model
        );
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(18)
            .x_label_area_size(50)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..1f64, 0f64..100f64)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("inclusion ratio (share of S's objects present in the target)")
            .y_desc("success (% of filtered pairs)")
            .x_labels(6)
            .y_labels(6)
            .draw()
            .map_err(|e| e.to_string())?;
        for curve in &summary.curves {
            let points: Vec<(f64, f64)> = curve
                .points
                .iter()
                .filter_map(|p| p.rate.percent().map(|y| (p.inclusion, y)))
                .collect();
            if points.is_empty() {
                continue;
            }
            let c = color(curve.system);
            chart
                .draw_series(LineSeries::new(points.clone(), c.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label(curve.system.label())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], c.stroke_width(2))
                });
            chart
                .draw_series(points.iter().map(|p| Circle::new(*p, 4, c.filled())))
                .map_err(|e| e.to_string())?;
        }
        if let Some(paper) = summary
            .paper
            .iter()
            .find(|p| p.system == System::PropertyRag)
        {
            let centres = [1.0 / 6.0, 0.5, 5.0 / 6.0];
            let points: Vec<(f64, f64)> = centres.iter().copied().zip(paper.ranges).collect();
            let grey = RGBColor(0, 0, 0);
            chart
                .draw_series(
                    points
                        .iter()
                        .map(|p| Cross::new(*p, 6, grey.stroke_width(2))),
                )
                .map_err(|e| e.to_string())?
                .label("GPT-4o Property (RAG), paper, by range")
                .legend(move |(x, y)| Cross::new((x + 11, y), 5, grey.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}
