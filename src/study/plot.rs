//! SVG plots with plotters, rendered into strings (the CLI writes them to `--out`).
//!
//! One helper, [`xy_plot`], covers every study: polylines (paths, level curves,
//! profiles), point markers and discs (obstacles, swept moving obstacles).
//!
//! The axes span every line, marker and disc that is not a faint helper (so a target's
//! path and an intercept point are always in view), and the legend is drawn in its own
//! column to the right of the plotting area, where it cannot cover data.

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

/// Radius (px) of the ring drawn for a named marker series (intercept points).
pub const MARKER_RADIUS: i32 = 7;

/// Width (px) of the legend column right of the plotting area.
fn legend_width(series: &[Series]) -> u32 {
    let longest = legend_entries(series).map(|s| s.name.chars().count()).max();
    match longest {
        None => 0,
        Some(n) => (44 + 8 * n as u32).clamp(110, 320),
    }
}

fn legend_entries(series: &[Series]) -> impl Iterator<Item = &Series> {
    series.iter().filter(|s| !s.name.is_empty() && !s.faint)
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

    /// A named marker at one point (e.g. the intercept point), drawn as a ring with a
    /// dot so that it stays visible on top of the paths.
    pub fn marker(name: impl Into<String>, point: (f64, f64), color: usize) -> Self {
        Self {
            name: name.into(),
            points: vec![point],
            color,
            markers: true,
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

/// Renders series and discs into an SVG document: the plotting area is
/// `fig.width` × `fig.height`, the legend (if any series is named) adds a column on the
/// right.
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
    let legend_w = legend_width(series);
    let root = SVGBackend::with_string(svg, (fig.width + legend_w, fig.height)).into_drawing_area();
    root.fill(&WHITE)?;
    let (plot_area, legend_area) = root.split_horizontally(fig.width);
    let mut chart = ChartBuilder::on(&plot_area)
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
    // Lines first, then markers on top of them (an intercept point sits on two paths).
    for s in series.iter().filter(|s| !s.markers) {
        let color = PALETTE[s.color % PALETTE.len()];
        let style = if s.faint {
            RGBColor(170, 170, 170).stroke_width(1)
        } else {
            color.stroke_width(2)
        };
        chart.draw_series(LineSeries::new(s.points.iter().copied(), style))?;
    }
    for s in series.iter().filter(|s| s.markers) {
        let color = PALETTE[s.color % PALETTE.len()];
        if s.name.is_empty() {
            chart.draw_series(s.points.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
        } else {
            chart.draw_series(s.points.iter().map(|&p| {
                EmptyElement::at(p)
                    + Circle::new((0, 0), MARKER_RADIUS, WHITE.filled())
                    + Circle::new((0, 0), MARKER_RADIUS, color.stroke_width(2))
                    + Circle::new((0, 0), 2, BLACK.filled())
            }))?;
        }
    }
    let mut y = 44;
    for s in legend_entries(series) {
        let color = PALETTE[s.color % PALETTE.len()];
        if s.markers {
            legend_area.draw(&Circle::new(
                (18, y),
                MARKER_RADIUS - 2,
                color.stroke_width(2),
            ))?;
        } else {
            legend_area.draw(&PathElement::new(
                vec![(6, y), (30, y)],
                color.stroke_width(2),
            ))?;
        }
        legend_area.draw(&Text::new(
            s.name.clone(),
            (38, y - 7),
            ("sans-serif", 13).into_font(),
        ))?;
        y += 20;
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

    /// The `x` attribute of the `<text>` element whose content is `label`.
    fn text_x(svg: &str, label: &str) -> f64 {
        let end = svg
            .find(&format!("{label}\n</text>"))
            .unwrap_or_else(|| panic!("no text {label}"));
        let start = svg[..end].rfind("<text").unwrap();
        let attrs = &svg[start..end];
        let x = attrs
            .split(" x=\"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap();
        x.parse().unwrap()
    }

    #[test]
    fn axes_cover_target_path_and_intercept_marker() {
        let series = [
            Series::line("pursuer", vec![(0.0, 0.0), (1.0, 0.5)], 0),
            Series::line("target", vec![(4.0, -3.0), (2.0, 0.5)], 7),
            Series::marker("intercept", (2.0, 0.5), 2),
            Series::faint(vec![(-50.0, -50.0), (50.0, 50.0)]),
        ];
        let (x0, x1, y0, y1) = bounds(&Figure::map("t"), &series, &[]);
        assert!(x0 < 0.0 && x1 > 4.0 && y0 < -3.0 && y1 > 0.5);
        // Faint helpers (level curves) do not stretch the axes.
        assert!(x0 > -10.0 && x1 < 10.0);
    }

    #[test]
    fn legend_sits_right_of_the_plotting_area_and_marker_is_drawn() {
        let fig = Figure::map("legend");
        let series = [
            Series::line("pursuer path", vec![(0.0, 0.0), (1.0, 1.0)], 0),
            Series::line("target", vec![(2.0, 0.0), (1.0, 1.0)], 1),
            Series::marker("intercept", (1.0, 1.0), 2),
        ];
        let svg = xy_plot(&fig, &series, &[]);
        let width = fig.width + legend_width(&series);
        assert!(
            svg.contains(&format!("width=\"{width}\"")),
            "{}",
            &svg[..200]
        );
        for label in ["pursuer path", "target", "intercept"] {
            assert!(
                text_x(&svg, label) >= fig.width as f64,
                "{label} inside the plot"
            );
        }
        // The intercept ring: white-filled and stroked circles of MARKER_RADIUS.
        let ring = format!("r=\"{MARKER_RADIUS}\"");
        assert!(svg.matches(&ring).count() >= 2, "no intercept marker");
        // No named series: no legend column.
        let plain = xy_plot(&fig, &[Series::faint(vec![(0.0, 0.0), (1.0, 1.0)])], &[]);
        assert!(plain.contains(&format!("width=\"{}\"", fig.width)));
    }
}
