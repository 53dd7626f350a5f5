//! The four-panel overview, drawn with plotters as PNG and SVG:
//! 1. position q vs reference q_ref (deg);
//! 2. error e (deg) with +-P95 lines;
//! 3. commanded goal current vs present current (raw) with the clamp rails at
//!    +-max_current_raw;
//! 4. zeta and |psi_hat| with lines at zeta0 and pi/2.
//!
//! Long runs are decimated (min and max per bucket) to at most [`MAX_POINTS`] points per series.
//! Text uses the bundled DejaVu Sans (ab_glyph), so no system font is needed.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::record::Row;

pub const WIDTH: u32 = 1400;
pub const HEIGHT: u32 = 1600;
pub const MAX_POINTS: usize = 4000;

static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        for style in [FontStyle::Normal, FontStyle::Bold] {
            if plotters::style::register_font("sans-serif", style, FONT).is_err() {
                panic!("the bundled DejaVu Sans is not a valid font");
            }
        }
    });
}

pub struct PlotInput<'a> {
    pub rows: &'a [Row],
    /// P95 of |e| (deg) for the +-P95 lines.
    pub p95_deg: f64,
    pub max_current_raw: f64,
    pub zeta0: f64,
    pub title: String,
}

pub fn render_png(path: &Path, input: &PlotInput) -> Result<(), String> {
    register_font();
    let root = BitMapBackend::new(path, (WIDTH, HEIGHT)).into_drawing_area();
    draw(&root, input).map_err(|e| format!("{}: {e}", path.display()))?;
    root.present().map_err(|e| format!("{}: {e}", path.display()))
}

pub fn render_svg(path: &Path, input: &PlotInput) -> Result<(), String> {
    register_font();
    let root = SVGBackend::new(path, (WIDTH, HEIGHT)).into_drawing_area();
    draw(&root, input).map_err(|e| format!("{}: {e}", path.display()))?;
    root.present().map_err(|e| format!("{}: {e}", path.display()))
}

/// Min/max decimation of (x, y) to at most `max` points, keeping order; NaN points dropped.
pub fn decimate(xy: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    let v: Vec<(f64, f64)> =
        xy.iter().copied().filter(|(x, y)| x.is_finite() && y.is_finite()).collect();
    if v.len() <= max || max < 4 {
        return v;
    }
    let buckets = max / 2;
    let per = v.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(max);
    for chunk in v.chunks(per) {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out
}

fn range(series: &[&[(f64, f64)]], lines: &[f64]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for s in series {
        for &(_, y) in *s {
            lo = lo.min(y);
            hi = hi.max(y);
        }
    }
    for &l in lines {
        if l.is_finite() {
            lo = lo.min(l);
            hi = hi.max(l);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-6 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

type DynErr = Box<dyn std::error::Error>;

/// One series of a panel: legend, colour, (t, y) points.
type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

struct Panel<'a> {
    caption: &'a str,
    y_label: &'a str,
    series: Vec<Series<'a>>,
    /// Horizontal lines: (legend, colour, y).
    lines: Vec<(String, RGBColor, f64)>,
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    x: (f64, f64),
    p: &Panel,
) -> Result<(), DynErr>
where
    DB::ErrorType: 'static,
{
    let refs: Vec<&[(f64, f64)]> = p.series.iter().map(|s| s.2.as_slice()).collect();
    let ys: Vec<f64> = p.lines.iter().map(|l| l.2).collect();
    let (y0, y1) = range(&refs, &ys);
    let mut chart = ChartBuilder::on(area)
        .caption(p.caption, ("sans-serif", 22))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(80)
        .build_cartesian_2d(x.0..x.1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(p.y_label)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (k, (name, colour, pts)) in p.series.iter().enumerate() {
        let c = *colour;
        let w = if k == 0 && p.series.len() > 1 { 5 } else { 2 };
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(w)))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(w)));
    }
    for (name, colour, y) in &p.lines {
        if !y.is_finite() {
            continue;
        }
        let c = *colour;
        chart
            .draw_series(DashedLineSeries::new(
                vec![(x.0, *y), (x.1, *y)],
                8,
                5,
                c.stroke_width(1),
            ))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(1)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 15))
        .draw()?;
    Ok(())
}

pub fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    input: &PlotInput,
) -> Result<(), DynErr>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let root = root.margin(10, 0, 0, 10).titled(&input.title, ("sans-serif", 28))?;
    let panels = root.split_evenly((4, 1));
    let r = input.rows;
    let deg = |v: f64| v.to_degrees();
    let col = |f: &dyn Fn(&Row) -> f64| {
        decimate(&r.iter().map(|x| (x.t, f(x))).collect::<Vec<_>>(), MAX_POINTS)
    };
    let (mut x0, mut x1) = r
        .iter()
        .map(|x| x.t)
        .filter(|t| t.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| (a.min(t), b.max(t)));
    if !(x0.is_finite() && x1 > x0) {
        (x0, x1) =
            (if x0.is_finite() { x0 } else { 0.0 }, if x0.is_finite() { x0 + 1.0 } else { 1.0 });
    }
    let blue = RGBColor(31, 119, 180);
    let orange = RGBColor(255, 127, 14);
    let red = RGBColor(214, 39, 40);
    let grey = RGBColor(90, 90, 90);
    let green = RGBColor(44, 160, 44);
    let purple = RGBColor(148, 103, 189);
    let p95 = input.p95_deg;
    let imax = input.max_current_raw;
    let list = [
        Panel {
            caption: "Position",
            y_label: "angle (deg)",
            // q_ref wide and light underneath, so it stays visible where q tracks it closely.
            series: vec![
                ("q_ref (deg)", RGBColor(170, 170, 170), col(&|x| deg(x.q_ref))),
                ("q (deg)", blue, col(&|x| deg(x.q))),
            ],
            lines: vec![],
        },
        Panel {
            caption: "Tracking error",
            y_label: "e (deg)",
            series: vec![("e (deg)", blue, col(&|x| deg(x.e)))],
            lines: vec![
                (format!("+P95 = {p95:.3} deg"), red, p95),
                (format!("-P95 = {:.3} deg", -p95), red, -p95),
            ],
        },
        Panel {
            caption: "Current",
            y_label: "current (raw)",
            series: vec![
                ("goal current (commanded, raw)", orange, col(&|x| x.goal_current_raw)),
                ("present current (measured, raw)", blue, col(&|x| x.present_current_raw)),
            ],
            lines: vec![
                (format!("+max_current_raw = {imax:.0}"), red, imax),
                (format!("-max_current_raw = {:.0}", -imax), red, -imax),
            ],
        },
        Panel {
            caption: "Nussbaum gain and NN weights",
            y_label: "zeta, |psi_hat|",
            series: vec![
                ("zeta", purple, col(&|x| x.zeta)),
                ("|psi_hat|", green, col(&|x| x.psi_hat_norm)),
            ],
            lines: vec![
                (format!("zeta0 = {:.4}", input.zeta0), grey, input.zeta0),
                ("pi/2".to_string(), red, std::f64::consts::FRAC_PI_2),
            ],
        },
    ];
    for (area, p) in panels.iter().zip(&list) {
        draw_panel(area, (x0, x1), p)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_extremes_and_bounds_the_count() {
        let xy: Vec<(f64, f64)> = (0..100_000)
            .map(|k| (k as f64, if k == 54_321 { 9.0 } else { (k as f64 * 0.01).sin() }))
            .collect();
        let d = decimate(&xy, 1000);
        assert!(d.len() <= 1000);
        assert!(d.iter().any(|p| p.1 == 9.0));
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0));
    }
}
