//! SVG plots with plotters, rendered into strings (the CLI writes them to `--out`).
//!
//! One helper, [`xy_plot`], covers every study: polylines (paths, level curves,
//! profiles), point markers and discs (obstacles, swept moving obstacles).

use plotters::prelude::*;

/// A polyline with a legend name (empty name: no legend entry).
#[derive(Debug, Clone, Default)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// Index into the palette; series with the same colour share it.
    pub color: usize,
    /// Thin grey line (level curves, helpers) instead of a coloured one.
    pub faint: bool,
    /// Draw markers instead of a line.
    pub markers: bool,
}

impl Series {
    /// A named coloured line.
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>, color: usize) -> Self {
        Self {
            name: name.into(),
            points,
            color,
            ..Default::default()
        }
    }

    /// An unnamed faint line.
    pub fn faint(points: Vec<(f64, f64)>) -> Self {
        Self {
            points,
            faint: true,
            ..Default::default()
        }
    }
}

/// A filled disc (obstacle), optionally faint (swept positions, buffers).
#[derive(Debug, Clone, Copy)]
pub struct Disc {
    pub x: f64,
    pub y: f64,
    pub r: f64,
    pub faint: bool,
}

/// Figure settings.
#[derive(Debug, Clone)]
pub struct Figure<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    /// Same scale on both axes (maps of paths).
    pub equal_aspect: bool,
    pub width: u32,
    pub height: u32,
}

impl<'a> Figure<'a> {
    /// A 720×560 figure.
    pub fn new(title: &'a str, x_label: &'a str, y_label: &'a str) -> Self {
        Self {
            title,
            x_label,
            y_label,
            equal_aspect: false,
            width: 720,
            height: 560,
        }
    }

    /// A map with equal axis scales.
    pub fn map(title: &'a str) -> Self {
        Self {
            equal_aspect: true,
            ..Self::new(title, "x (m)", "y (m)")
        }
    }
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// Renders series and discs into an SVG document.
pub fn xy_plot(fig: &Figure, series: &[Series], discs: &[Disc]) -> String {
    let mut svg = String::new();
    // Errors inside plotters only arise from the backend; a String backend cannot fail
    // on IO, so a failure leaves a partial but valid-as-possible document.
    let _ = draw(&mut svg, fig, series, discs);
    svg
}

fn bounds(fig: &Figure, series: &[Series], discs: &[Disc]) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in series.iter().filter(|s| !s.faint) {
        for &(x, y) in &s.points {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    for d in discs {
        x0 = x0.min(d.x - d.r);
        x1 = x1.max(d.x + d.r);
        y0 = y0.min(d.y - d.r);
        y1 = y1.max(d.y + d.r);
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let pad_x = ((x1 - x0) * 0.05).max(1e-3);
    let pad_y = ((y1 - y0) * 0.05).max(1e-3);
    let (mut x0, mut x1, mut y0, mut y1) = (x0 - pad_x, x1 + pad_x, y0 - pad_y, y1 + pad_y);
    if fig.equal_aspect {
        let aspect = (fig.height as f64 - 90.0) / (fig.width as f64 - 90.0);
        let (w, h) = (x1 - x0, y1 - y0);
        if h / w < aspect {
            let nh = w * aspect;
            y0 -= (nh - h) / 2.0;
            y1 += (nh - h) / 2.0;
        } else {
            let nw = h / aspect;
            x0 -= (nw - w) / 2.0;
            x1 += (nw - w) / 2.0;
        }
    }
    (x0, x1, y0, y1)
}

fn draw(
    svg: &mut String,
    fig: &Figure,
    series: &[Series],
    discs: &[Disc],
) -> Result<(), Box<dyn std::error::Error>> {
    let (x0, x1, y0, y1) = bounds(fig, series, discs);
    let root = SVGBackend::with_string(svg, (fig.width, fig.height)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(fig.title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(fig.x_label)
        .y_desc(fig.y_label)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for d in discs {
        let n = 48;
        let pts: Vec<(f64, f64)> = (0..=n)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / n as f64;
                (d.x + d.r * a.cos(), d.y + d.r * a.sin())
            })
            .collect();
        let fill = if d.faint {
            RGBColor(120, 120, 120).mix(0.12)
        } else {
            RGBColor(90, 90, 90).mix(0.45)
        };
        chart.draw_series(std::iter::once(Polygon::new(pts, fill.filled())))?;
    }
    for s in series {
        let color = PALETTE[s.color % PALETTE.len()];
        if s.faint {
            chart.draw_series(LineSeries::new(
                s.points.iter().copied(),
                RGBColor(170, 170, 170).stroke_width(1),
            ))?;
            continue;
        }
        let drawn = if s.markers {
            chart.draw_series(s.points.iter().map(|&p| Circle::new(p, 3, color.filled())))?
        } else {
            chart.draw_series(LineSeries::new(
                s.points.iter().copied(),
                color.stroke_width(2),
            ))?
        };
        if !s.name.is_empty() {
            drawn.label(s.name.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
        }
    }
    if series.iter().any(|s| !s.name.is_empty() && !s.faint) {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_svg_with_text() {
        let s = xy_plot(
            &Figure::map("test"),
            &[Series::line("path", vec![(0.0, 0.0), (1.0, 1.0)], 0)],
            &[Disc {
                x: 0.5,
                y: 0.2,
                r: 0.1,
                faint: false,
            }],
        );
        assert!(s.starts_with("<svg"));
        assert!(s.contains("path"));
        assert!(s.contains("<text"));
    }
}
