//! Figures, PNG and SVG, drawn with plotters from plain data.
//!
//! The font (DejaVu Sans, its licence in `assets/`) is compiled in, so the
//! figures look the same on every machine and need no system fonts.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The bytes are a valid TTF compiled in; failure would only lose text.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// A line series.
#[derive(Clone, Debug)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

/// A shaded band between two curves, with its median line.
#[derive(Clone, Debug)]
pub struct Band {
    pub label: String,
    pub x: Vec<f64>,
    pub lo: Vec<f64>,
    pub mid: Vec<f64>,
    pub hi: Vec<f64>,
}

/// A horizontal reference line with a label.
#[derive(Clone, Debug)]
pub struct HLine {
    pub y: f64,
    pub label: String,
}

/// One panel of line plots.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub bands: Vec<Band>,
    pub hlines: Vec<HLine>,
    /// The x range when the data cannot give it (a panel with nothing to
    /// draw still shows its time axis); `None` takes it from the data.
    pub x_span: Option<(f64, f64)>,
}

/// Bars (a histogram or a tornado), horizontal or vertical.
#[derive(Clone, Debug, Default)]
pub struct Bars {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// (left edge, right edge, height) for a histogram.
    pub bins: Vec<(f64, f64, f64)>,
    /// A vertical marker (a limit) with its label.
    pub vline: Option<(f64, String)>,
}

const COLORS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
];

/// The colour of series `i`.
pub fn color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

fn bounds(panel: &Panel) -> (f64, f64, f64, f64) {
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for s in &panel.series {
        for &(x, y) in &s.points {
            xs.push(x);
            ys.push(y);
        }
    }
    for b in &panel.bands {
        xs.extend(&b.x);
        ys.extend(&b.lo);
        ys.extend(&b.hi);
    }
    ys.extend(panel.hlines.iter().map(|h| h.y));
    let fin = |v: &Vec<f64>| v.iter().copied().filter(|x| x.is_finite()).collect::<Vec<_>>();
    let (xs, ys) = (fin(&xs), fin(&ys));
    let x0 = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let x1 = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let y0 = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let y1 = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (x0, x1) = match panel.x_span {
        Some(span) if !x0.is_finite() => span,
        _ => (x0, x1),
    };
    if !x0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };
    if !y0.is_finite() {
        // Nothing to draw on the y axis (every value undefined): a unit range.
        return (x0, x1, 0.0, 1.0);
    }
    // 6 % of the span on either side (a flat series: of its value, or 0.5):
    // a fixed minimum would dwarf an index or a share in [0, 1].
    let pad = if y1 > y0 { (y1 - y0) * 0.06 } else { (y0.abs() * 0.06).max(0.5) };
    (x0, x1, y0 - pad, y1 + pad)
}

/// One entry of a panel's legend: its label, colour and whether its line
/// is dashed (a reference line).
struct Entry {
    label: String,
    color: RGBColor,
    dashed: bool,
}

/// The legend of a panel, drawn beside the plotting area (never over the
/// data): every band and series when there is more than one curve, and the
/// reference lines when there are several (a single one is labelled on the
/// plot, where it cannot collide with another).
fn legend(panel: &Panel) -> Vec<Entry> {
    let mut out = Vec::new();
    if !panel.series.is_empty() || panel.bands.len() > 1 {
        for (i, b) in panel.bands.iter().enumerate() {
            out.push(Entry { label: b.label.clone(), color: color(i), dashed: false });
        }
        for (i, s) in panel.series.iter().enumerate() {
            out.push(Entry { label: s.label.clone(), color: color(i + panel.bands.len()), dashed: false });
        }
    }
    if panel.hlines.len() > 1 {
        for (i, h) in panel.hlines.iter().enumerate() {
            out.push(Entry { label: h.label.clone(), color: hline_color(panel, i), dashed: true });
        }
    }
    out
}

/// The colour of reference line `i`: black when it is the only one (its
/// label is on the plot), else the next colours after the curves'.
fn hline_color(panel: &Panel, i: usize) -> RGBColor {
    if panel.hlines.len() > 1 {
        color(panel.bands.len() + panel.series.len() + i)
    } else {
        BLACK
    }
}

/// Pixels of legend column for `entries`: the longest label at about 6.6
/// pixels a character at the legend's 13-pixel font, and the line sample.
fn legend_width(entries: &[Entry]) -> u32 {
    let chars = entries.iter().map(|e| e.label.chars().count()).max().unwrap_or(0) as f64;
    (chars * 6.6 + 40.0).clamp(90.0, 240.0) as u32
}

fn draw_legend<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, entries: &[Entry]) -> Result<(), DrawError> {
    // Level with the top of the plotting area (below the caption).
    let (x, mut y) = (6, 46);
    for e in entries {
        let style = e.color.stroke_width(2);
        if e.dashed {
            for k in 0..3 {
                area.draw(&PathElement::new(vec![(x + 8 * k, y), (x + 8 * k + 5, y)], style))?;
            }
        } else {
            area.draw(&PathElement::new(vec![(x, y), (x + 21, y)], style))?;
        }
        area.draw(&Text::new(e.label.clone(), (x + 28, y - 7), ("sans-serif", 13)))?;
        y += 19;
    }
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel) -> Result<(), DrawError> {
    let entries = legend(panel);
    if entries.is_empty() {
        return draw_plot(area, panel);
    }
    let width = area.dim_in_pixel().0;
    let (plot, side) = area.split_horizontally(width.saturating_sub(legend_width(&entries)));
    draw_plot(&plot, panel)?;
    draw_legend(&side, &entries)
}

/// The plotting area of a panel: axes, bands, series and reference lines.
fn draw_plot<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel) -> Result<(), DrawError> {
    let (x0, x1, y0, y1) = bounds(panel);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 15))
        .draw()?;
    for (i, b) in panel.bands.iter().enumerate() {
        let c = color(i);
        let mut poly: Vec<(f64, f64)> = b.x.iter().copied().zip(b.hi.iter().copied()).collect();
        poly.extend(b.x.iter().copied().zip(b.lo.iter().copied()).rev());
        chart.draw_series(std::iter::once(Polygon::new(poly, c.mix(0.18).filled())))?;
        chart.draw_series(LineSeries::new(b.x.iter().copied().zip(b.mid.iter().copied()), c.stroke_width(2)))?;
    }
    let offset = panel.bands.len();
    for (i, s) in panel.series.iter().enumerate() {
        let c = color(i + offset);
        chart.draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))?;
    }
    for (i, h) in panel.hlines.iter().enumerate() {
        let c = hline_color(panel, i);
        let dashes = (0..60).map(|k| {
            let a = x0 + (x1 - x0) * (2 * k) as f64 / 120.0;
            let b = x0 + (x1 - x0) * (2 * k + 1) as f64 / 120.0;
            PathElement::new(vec![(a, h.y), (b, h.y)], c.stroke_width(1))
        });
        chart.draw_series(dashes)?;
        if panel.hlines.len() == 1 {
            chart.draw_series(std::iter::once(Text::new(
                h.label.clone(),
                (x0 + (x1 - x0) * 0.01, h.y + (y1 - y0) * 0.012),
                ("sans-serif", 13),
            )))?;
        }
    }
    Ok(())
}

fn draw_bars<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, bars: &Bars) -> Result<(), DrawError> {
    let x0 = bars.bins.iter().map(|b| b.0).fold(f64::INFINITY, f64::min);
    let mut x1 = bars.bins.iter().map(|b| b.1).fold(f64::NEG_INFINITY, f64::max);
    let (mut lo, mut hi) = (x0, x1);
    if let Some((v, _)) = &bars.vline {
        lo = lo.min(*v);
        hi = hi.max(*v);
        x1 = hi;
    }
    let span = (hi - lo).max(1e-9);
    let (lo, hi) = (lo - 0.03 * span, x1.max(hi) + 0.03 * span);
    let ymax = bars.bins.iter().map(|b| b.2).fold(0.0, f64::max).max(1e-12) * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(&bars.title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(lo..hi, 0.0..ymax)?;
    chart
        .configure_mesh()
        .x_desc(&bars.x_label)
        .y_desc(&bars.y_label)
        .y_label_formatter(&|v| format!("{v:.0}"))
        .label_style(("sans-serif", 12))
        .axis_desc_style(("sans-serif", 14))
        .draw()?;
    chart.draw_series(
        bars.bins.iter().map(|&(a, b, h)| Rectangle::new([(a, 0.0), (b, h)], color(0).mix(0.7).filled())),
    )?;
    if let Some((v, label)) = &bars.vline {
        chart.draw_series(std::iter::once(PathElement::new(vec![(*v, 0.0), (*v, ymax)], RED.stroke_width(2))))?;
        chart.draw_series(std::iter::once(Text::new(label.clone(), (*v, ymax * 0.95), ("sans-serif", 13))))?;
    }
    Ok(())
}

/// One item of a figure grid.
pub enum Item<'a> {
    Lines(&'a Panel),
    Bars(&'a Bars),
}

fn draw_grid<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, items: &[Item], cols: usize) -> Result<(), DrawError> {
    root.fill(&WHITE)?;
    let cols = cols.max(1);
    let rows = items.len().div_ceil(cols).max(1);
    let areas = root.split_evenly((rows, cols));
    for (item, area) in items.iter().zip(areas.iter()) {
        match item {
            Item::Lines(p) => draw_panel(area, p)?,
            Item::Bars(b) => draw_bars(area, b)?,
        }
    }
    root.present()?;
    Ok(())
}

/// What the plotting library said when a drawing call failed.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct DrawError(String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for DrawError {
    fn from(e: DrawingAreaErrorKind<E>) -> DrawError {
        DrawError(e.to_string())
    }
}

/// A figure that could not be drawn: its file and why (the plotting
/// library's message).
#[derive(Debug, thiserror::Error)]
#[error("{file}: {why}")]
pub struct FigureError {
    pub file: String,
    pub why: String,
}

/// One figure, drawn twice: an SVG document and a PNG image, as bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct Figure {
    /// File stem: the figure is `<stem>.svg` and `<stem>.png`.
    pub stem: String,
    pub svg: String,
    pub png: Vec<u8>,
}

impl Figure {
    /// Draw with `draw` on an SVG and on a bitmap of `size` pixels.
    fn draw(
        stem: &str,
        size: (u32, u32),
        draw_svg: impl FnOnce(DrawingArea<SVGBackend, Shift>) -> Result<(), DrawError>,
        draw_png: impl FnOnce(DrawingArea<BitMapBackend, Shift>) -> Result<(), DrawError>,
    ) -> Result<Figure, FigureError> {
        register_font();
        let failed =
            |ext: &'static str| move |why: DrawError| FigureError { file: format!("{stem}.{ext}"), why: why.0 };
        let mut svg = String::new();
        draw_svg(SVGBackend::with_string(&mut svg, size).into_drawing_area()).map_err(failed("svg"))?;
        let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
        draw_png(BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area()).map_err(failed("png"))?;
        let mut png = Vec::new();
        image::ImageEncoder::write_image(
            image::codecs::png::PngEncoder::new(&mut png),
            &rgb,
            size.0,
            size.1,
            image::ColorType::Rgb8,
        )
        .map_err(|e| failed("png")(DrawError(e.to_string())))?;
        Ok(Figure { stem: stem.to_string(), svg, png })
    }
}

/// Draw `items` in a grid of `cols` columns, each panel `w x h` pixels.
pub fn render(stem: &str, items: &[Item], cols: usize, w: u32, h: u32) -> Result<Figure, FigureError> {
    let cols_u = cols.max(1) as u32;
    let rows = items.len().div_ceil(cols.max(1)).max(1) as u32;
    let size = (w * cols_u, h * rows);
    Figure::draw(stem, size, |a| draw_grid(a, items, cols), |a| draw_grid(a, items, cols))
}

/// A tornado chart: one horizontal bar per parameter, largest first.
#[derive(Clone, Debug, Default)]
pub struct Tornado {
    pub title: String,
    pub x_label: String,
    /// (parameter, value), drawn top to bottom in this order.
    pub bars: Vec<(String, f64)>,
}

fn draw_tornado<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, t: &Tornado) -> Result<(), DrawError> {
    root.fill(&WHITE)?;
    let n = t.bars.len().max(1);
    let vmin = t.bars.iter().map(|b| b.1).fold(0.0, f64::min);
    let vmax = t.bars.iter().map(|b| b.1).fold(0.0, f64::max);
    let span = (vmax - vmin).max(1e-9);
    // Room on the left for the parameter names.
    let (x0, x1) = (vmin - 0.45 * span, vmax + 0.08 * span);
    let mut chart = ChartBuilder::on(&root)
        .caption(&t.title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(10)
        .build_cartesian_2d(x0..x1, 0.0..n as f64)?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .disable_y_axis()
        .x_desc(&t.x_label)
        .label_style(("sans-serif", 12))
        .axis_desc_style(("sans-serif", 14))
        .draw()?;
    for (i, (name, v)) in t.bars.iter().enumerate() {
        let y = (n - 1 - i) as f64;
        let c = if *v >= 0.0 { color(1) } else { color(0) };
        chart.draw_series(std::iter::once(Rectangle::new([(0.0, y + 0.18), (*v, y + 0.82)], c.mix(0.8).filled())))?;
        chart.draw_series(std::iter::once(Text::new(
            format!("{name}  {v:+.3}"),
            (x0 + 0.01 * span, y + 0.62),
            ("sans-serif", 13),
        )))?;
    }
    chart.draw_series(std::iter::once(PathElement::new(vec![(0.0, 0.0), (0.0, n as f64)], BLACK.stroke_width(1))))?;
    root.present()?;
    Ok(())
}

/// Draw a tornado chart of `w x h` pixels.
pub fn render_tornado(stem: &str, t: &Tornado, w: u32, h: u32) -> Result<Figure, FigureError> {
    Figure::draw(stem, (w, h), |a| draw_tornado(a, t), |a| draw_tornado(a, t))
}
