//! Study plots with plotters (PNG and SVG, the bundled DejaVu Sans as in npid-logger):
//! history.{png,svg} (each COMPLETE trial's value and the best so far, by trial number) and
//! params.{png,svg} (value against each parameter, one panel per parameter). Penalised trials
//! (value >= 1e5, the archive's 1e6 + ...) would flatten the axis: they are drawn at the top
//! edge in red and counted in the title, not hidden. Imported hardware trials are green.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::journal::Trial;
use crate::sampler::State;
use crate::study::Study;

static FONT: &[u8] = include_bytes!("../../logger/assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();
const PENALTY_FLOOR: f64 = 1.0e5;

fn register_font() {
    REGISTER.call_once(|| {
        for style in [FontStyle::Normal, FontStyle::Bold] {
            if plotters::style::register_font("sans-serif", style, FONT).is_err() {
                panic!("the bundled DejaVu Sans is not a valid font");
            }
        }
    });
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn is_hardware(t: &Trial) -> bool {
    t.user_attrs.get("source").and_then(crate::pyjson::Value::as_str) == Some("hardware")
}

struct Data {
    /// (number, value) of COMPLETE unpenalised trials (twin or other; hardware ones apart).
    ok: Vec<(f64, f64)>,
    ok_hw: Vec<(f64, f64)>,
    /// numbers of penalised COMPLETE trials.
    penalised: Vec<f64>,
    best: Vec<(f64, f64)>,
    y_range: (f64, f64),
}

fn data(trials: &[&Trial]) -> Data {
    let mut ok = Vec::new();
    let mut ok_hw = Vec::new();
    let mut penalised = Vec::new();
    let mut best = Vec::new();
    let mut b = f64::INFINITY;
    for t in trials.iter().filter(|t| t.state == State::Complete) {
        let Some(v) = t.value().filter(|v| v.is_finite()) else { continue };
        if v >= PENALTY_FLOOR {
            penalised.push(t.number as f64);
        } else if is_hardware(t) {
            ok_hw.push((t.number as f64, v));
        } else {
            ok.push((t.number as f64, v));
        }
        if v < b {
            b = v;
        }
        if b < PENALTY_FLOOR {
            best.push((t.number as f64, b));
        }
    }
    let lo = ok.iter().chain(&ok_hw).map(|p| p.1).fold(f64::INFINITY, f64::min);
    let hi = ok.iter().chain(&ok_hw).map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    let y_range = if lo.is_finite() {
        let pad = ((hi - lo) * 0.08).max(1e-3);
        (lo - pad, hi + pad)
    } else {
        (0.0, 1.0)
    };
    Data { ok, ok_hw, penalised, best, y_range }
}

fn history<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    name: &str,
    trials: &[&Trial],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let d = data(trials);
    let n = trials.iter().map(|t| t.number).max().unwrap_or(0) as f64 + 1.0;
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("{name}: optimisation history ({} penalised at the top)", d.penalised.len()),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5..n, d.y_range.0..d.y_range.1)?;
    chart
        .configure_mesh()
        .x_desc("trial number")
        .y_desc("objective J")
        .label_style(("sans-serif", 14))
        .draw()?;
    chart
        .draw_series(d.ok.iter().map(|&(x, y)| Circle::new((x, y), 3, BLUE.filled())))?
        .label("trial")
        .legend(|(x, y)| Circle::new((x, y), 3, BLUE.filled()));
    let green = RGBColor(0, 150, 0);
    chart
        .draw_series(d.ok_hw.iter().map(|&(x, y)| Circle::new((x, y), 4, green.filled())))?
        .label("hardware (imported)")
        .legend(move |(x, y)| Circle::new((x, y), 4, green.filled()));
    chart
        .draw_series(
            d.penalised.iter().map(|&x| TriangleMarker::new((x, d.y_range.1), 5, RED.filled())),
        )?
        .label("penalised (>= 1e5)")
        .legend(|(x, y)| TriangleMarker::new((x, y), 5, RED.filled()));
    chart
        .draw_series(LineSeries::new(d.best.iter().copied(), BLACK.stroke_width(2)))?
        .label("best so far")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()?;
    Ok(())
}

fn params<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    name: &str,
    study: &Study,
    trials: &[&Trial],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let root =
        root.titled(&format!("{name}: objective against each parameter"), ("sans-serif", 22))?;
    let k = study.space.len().max(1);
    let cols = k.min(4);
    let rows = k.div_ceil(cols);
    let panels = root.split_evenly((rows, cols));
    let d = data(trials);
    for (p, area) in study.space.iter().zip(panels.iter()) {
        let pts: Vec<(f64, f64, bool, bool)> = trials
            .iter()
            .filter(|t| t.state == State::Complete)
            .filter_map(|t| {
                let v = t.value().filter(|v| v.is_finite())?;
                let (x, _) = t.params.get(&p.name)?;
                Some((*x, v, v >= PENALTY_FLOOR, is_hardware(t)))
            })
            .collect();
        let (lo, hi) = match p.dist {
            crate::space::Distribution::Float { low, high, .. } => (low, high),
            crate::space::Distribution::Int { low, high, .. } => (low as f64, high as f64),
            crate::space::Distribution::Categorical { ref choices } => {
                (0.0, (choices.len() - 1) as f64)
            }
        };
        let pad = ((hi - lo) * 0.03).max(1e-9);
        let mut chart = ChartBuilder::on(area)
            .caption(&p.name, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d((lo - pad)..(hi + pad), d.y_range.0..d.y_range.1)?;
        chart.configure_mesh().x_labels(4).label_style(("sans-serif", 11)).draw()?;
        chart.draw_series(pts.iter().map(|&(x, y, pen, hw)| {
            if pen {
                TriangleMarker::new((x, d.y_range.1), 4, RED.filled()).into_dyn()
            } else if hw {
                Circle::new((x, y), 4, RGBColor(0, 150, 0).filled()).into_dyn()
            } else {
                Circle::new((x, y), 3, BLUE.filled()).into_dyn()
            }
        }))?;
    }
    Ok(())
}

/// Writes history.png/svg and params.png/svg into `dir` (created); the paths written.
pub fn write_all(
    dir: &Path,
    name: &str,
    study: &Study,
    trials: &[&Trial],
) -> Result<Vec<PathBuf>, String> {
    register_font();
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut out = Vec::new();
    let err = |p: &Path, e: Box<dyn std::error::Error>| format!("{}: {e}", p.display());
    let p = dir.join("history.png");
    {
        let root = BitMapBackend::new(&p, (1200, 700)).into_drawing_area();
        history(&root, name, trials).map_err(|e| err(&p, e))?;
        root.present().map_err(|e| format!("{}: {e}", p.display()))?;
    }
    out.push(p);
    let p = dir.join("history.svg");
    {
        let root = SVGBackend::new(&p, (1200, 700)).into_drawing_area();
        history(&root, name, trials).map_err(|e| err(&p, e))?;
        root.present().map_err(|e| format!("{}: {e}", p.display()))?;
    }
    out.push(p);
    let size = (1400, 350 * study.space.len().div_ceil(4).max(1) as u32 + 50);
    let p = dir.join("params.png");
    {
        let root = BitMapBackend::new(&p, size).into_drawing_area();
        params(&root, name, study, trials).map_err(|e| err(&p, e))?;
        root.present().map_err(|e| format!("{}: {e}", p.display()))?;
    }
    out.push(p);
    let p = dir.join("params.svg");
    {
        let root = SVGBackend::new(&p, size).into_drawing_area();
        params(&root, name, study, trials).map_err(|e| err(&p, e))?;
        root.present().map_err(|e| format!("{}: {e}", p.display()))?;
    }
    out.push(p);
    Ok(out)
}
