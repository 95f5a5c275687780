//! PNG line plots (plotters, bitmap backend, an embedded DejaVu Sans so no system fonts are needed).

use anyhow::anyhow;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: Once = Once::new();

fn register_font() {
    FONT.call_once(|| {
        // The font is embedded, so registration cannot fail for a missing file; a malformed
        // font would show up as missing text, not as an error worth aborting a plot for.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, include_bytes!("../../assets/fonts/DejaVuSans.ttf"));
    });
}

const COLOURS: [RGBColor; 6] = [RGBColor(31, 119, 180), RGBColor(255, 127, 14), RGBColor(44, 160, 44), RGBColor(214, 39, 40), RGBColor(148, 103, 189), RGBColor(140, 86, 75)];

/// A named line: its `(x, y)` points.
pub type Series = (String, Vec<(f64, f64)>);

/// Draw named `(x, y)` series as lines with markers.
pub fn lines(path: &Path, title: &str, xlabel: &str, ylabel: &str, series: &[Series]) -> anyhow::Result<()> {
    register_font();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    let xs = series.iter().flat_map(|(_, p)| p.iter().map(|q| q.0));
    let ys = series.iter().flat_map(|(_, p)| p.iter().map(|q| q.1));
    let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
    let y1 = ys.fold(0.0f64, f64::max).max(1e-6) * 1.1;
    let root = BitMapBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, 0.0..y1)
        .map_err(|e| err(&e))?;
    chart.configure_mesh().x_desc(xlabel).y_desc(ylabel).draw().map_err(|e| err(&e))?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        let style = if name.contains("int8") { c.stroke_width(1) } else { c.stroke_width(3) };
        chart.draw_series(LineSeries::new(pts.iter().copied(), style)).map_err(|e| err(&e))?.label(name.as_str()).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled()))).map_err(|e| err(&e))?;
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).position(SeriesLabelPosition::UpperLeft).draw().map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// Draw grouped bars: one group per category, one bar per named series, on a log10 y axis
/// (values ≤ 0 are drawn at the axis floor `y_min`).
pub fn bars_log(path: &Path, title: &str, ylabel: &str, categories: &[String], series: &[(String, Vec<f64>)], y_min: f64) -> anyhow::Result<()> {
    register_font();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    // Head-room above the tallest bar for the legend.
    let y_max = series.iter().flat_map(|(_, v)| v.iter().copied()).fold(y_min * 10.0, f64::max) * 60.0;
    let root = BitMapBackend::new(path, (1500, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let n = categories.len();
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(70)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..n as f64, (y_min..y_max).log_scale())
        .map_err(|e| err(&e))?;
    let cats = categories.to_vec();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n * 2 + 1)
        .x_label_formatter(&move |x| {
            let i = x.floor() as usize;
            if (x - x.floor() - 0.5).abs() < 0.05 { cats.get(i).cloned().unwrap_or_default() } else { String::new() }
        })
        .x_label_style(("sans-serif", 12))
        .y_desc(ylabel)
        .draw()
        .map_err(|e| err(&e))?;
    let k = series.len().max(1) as f64;
    for (s, (name, values)) in series.iter().enumerate() {
        let c = COLOURS[s % COLOURS.len()];
        let w = 0.8 / k;
        chart
            .draw_series(values.iter().enumerate().map(|(i, &v)| {
                let x0 = i as f64 + 0.1 + w * s as f64;
                Rectangle::new([(x0, y_min), (x0 + w * 0.9, v.max(y_min))], c.filled())
            }))
            .map_err(|e| err(&e))?
            .label(name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], c.filled()));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).position(SeriesLabelPosition::UpperRight).draw().map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// A stack of panels sharing a time axis: named `(t, y)` lines per panel, over shaded spans
/// (`shading`: per frame a flag and its colour; frame `k` spans `[k, k+1) / rate_hz`).
pub fn timeline(path: &Path, title: &str, panels: &[(&str, Vec<Series>)], shading: &[(Vec<bool>, RGBColor)], rate_hz: f64) -> anyhow::Result<()> {
    register_font();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    let root = BitMapBackend::new(path, (1200, 380 * panels.len().max(1) as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root.titled(title, ("sans-serif", 20)).map_err(|e| err(&e))?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    let frames = shading.iter().map(|(f, _)| f.len()).max().unwrap_or(0);
    let x1 = (frames as f64 / rate_hz).max(1.0);
    for (area, (ylabel, series)) in areas.iter().zip(panels) {
        // The top of the axis: the 99th percentile, so that one wild frame does not flatten the rest.
        let mut ys: Vec<f64> = series.iter().flat_map(|(_, p)| p.iter().map(|q| q.1)).filter(|y| y.is_finite()).collect();
        ys.sort_by(f64::total_cmp);
        let y1 = ys.get(ys.len().saturating_sub(1).min(ys.len() * 99 / 100)).copied().unwrap_or(1.0).max(1e-6) * 1.2;
        let mut chart = ChartBuilder::on(area).margin(10).x_label_area_size(36).y_label_area_size(60).build_cartesian_2d(0.0..x1, 0.0..y1).map_err(|e| err(&e))?;
        chart.configure_mesh().x_desc("time (s)").y_desc(*ylabel).draw().map_err(|e| err(&e))?;
        for (flags, colour) in shading {
            let spans = flags.iter().enumerate().filter(|(_, &f)| f).map(|(k, _)| Rectangle::new([(k as f64 / rate_hz, 0.0), ((k + 1) as f64 / rate_hz, y1)], colour.mix(0.6).filled()));
            chart.draw_series(spans).map_err(|e| err(&e))?;
        }
        for (i, (name, pts)) in series.iter().enumerate() {
            let c = COLOURS[i % COLOURS.len()];
            let clipped: Vec<(f64, f64)> = pts.iter().map(|&(x, y)| (x, y.min(y1))).collect();
            chart.draw_series(LineSeries::new(clipped, c.stroke_width(2))).map_err(|e| err(&e))?.label(name.as_str()).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).position(SeriesLabelPosition::UpperRight).draw().map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
