//! The samples CSV. Column order: `t`, `q_meas_rad`, the companion's internal columns
//! ([`npid::replay::COLUMNS`], same names and units), then [`REGISTER_COLUMNS`], then the
//! caller's extras. Every field is a number (flags 0/1, enums as their integer codes, NaN for a
//! value the law does not produce), so `npid replay --log` and [`npid::replay::Log::parse`] read
//! the file back.

use std::io::{self, Write};

use npid::replay::COLUMNS;
use npid::{ControllerParams, Sample};

/// The header of the companion repository's published logs
/// (data/best_results/raw/nuss_break_c12a_300.csv), in its order. Every samples CSV contains
/// each of these names.
pub const COMPANION_COLUMNS: [&str; 26] = [
    "t",
    "q_ref_rad",
    "q_meas_rad",
    "qd_ref_rad_s",
    "qd_meas_rad_s",
    "e_rad",
    "e_dot_rad_s",
    "e_int",
    "psi",
    "psi_dot",
    "kappa_delta",
    "nussbaum_n",
    "zeta",
    "zeta_dot",
    "u_cmd",
    "u_aux",
    "u_robust",
    "u_fric",
    "tail_activation",
    "max_control_eff",
    "current_from_u_raw",
    "goal_current_raw",
    "slew_boost",
    "max_current_slew_eff_raw_s",
    "present_current_raw",
    "psi_hat_norm",
];

/// Columns after the companion's internals: the registers of the cycle and our flags.
pub const REGISTER_COLUMNS: [&str; 7] = [
    "present_current_raw",
    "present_position_raw",
    "present_velocity_raw",
    "qd_raw_rad_s",
    "goal_current_register",
    "saturated",
    "tripped",
];

/// The register values of one cycle (raw units).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Registers {
    pub present_current_raw: i32,
    pub present_position_raw: i32,
    pub present_velocity_raw: i32,
    /// The integer written to Goal Current.
    pub goal_current_register: i32,
}

/// One extra field. Integers print exactly; floats with 10 decimals like the companion columns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    I(i64),
    U(u64),
    F(f64),
}

/// A samples CSV being written: the header is written by [`SampleCsv::new`], one line per
/// [`SampleCsv::row`]. Buffering and flushing are the caller's (wrap a file in a `BufWriter`).
pub struct SampleCsv<W: Write> {
    w: W,
    params: ControllerParams,
    cols: Vec<usize>,
    extras: usize,
    rows: u64,
}

impl<W: Write> SampleCsv<W> {
    /// `all_columns`: write the NPID-only columns for a PID law too (as NaN from the sample);
    /// `false` leaves them out for PID laws, as `npid sim` does. `extras` are appended after
    /// [`REGISTER_COLUMNS`]; every row must then give exactly that many values.
    pub fn new(
        mut w: W,
        params: ControllerParams,
        all_columns: bool,
        extras: &[&str],
    ) -> io::Result<Self> {
        let npid_law = matches!(params.law, npid::Law::Npid(_));
        let cols: Vec<usize> = COLUMNS
            .iter()
            .enumerate()
            .filter(|(_, (_, npid_only, _))| all_columns || npid_law || !npid_only)
            .map(|(k, _)| k)
            .collect();
        write!(w, "t,q_meas_rad")?;
        for &k in &cols {
            write!(w, ",{}", COLUMNS[k].0)?;
        }
        for c in REGISTER_COLUMNS.iter().chain(extras) {
            write!(w, ",{c}")?;
        }
        writeln!(w)?;
        Ok(SampleCsv { w, params, cols, extras: extras.len(), rows: 0 })
    }

    /// The header's column names, in order (as written).
    pub fn header(&self, extras: &[&str]) -> Vec<String> {
        let mut h = vec!["t".to_string(), "q_meas_rad".to_string()];
        h.extend(self.cols.iter().map(|&k| COLUMNS[k].0.to_string()));
        h.extend(REGISTER_COLUMNS.iter().chain(extras).map(|s| s.to_string()));
        h
    }

    /// Writes one line. Panics if `extra.len()` differs from the extras given to `new`.
    pub fn row(&mut self, s: &Sample, r: &Registers, extra: &[Value]) -> io::Result<()> {
        assert_eq!(extra.len(), self.extras, "SampleCsv::row: wrong number of extra values");
        let w = &mut self.w;
        write!(w, "{:.6},{:.10}", s.t, s.q)?;
        for &k in &self.cols {
            write!(w, ",{:.10}", (COLUMNS[k].2)(s, &self.params))?;
        }
        write!(
            w,
            ",{},{},{},{:.10},{},{},{}",
            r.present_current_raw,
            r.present_position_raw,
            r.present_velocity_raw,
            s.qd_raw,
            r.goal_current_register,
            s.law.saturated as u8,
            s.trip.is_some() as u8
        )?;
        for v in extra {
            match v {
                Value::I(x) => write!(w, ",{x}")?,
                Value::U(x) => write!(w, ",{x}")?,
                Value::F(x) => write!(w, ",{x:.10}")?,
            }
        }
        writeln!(w)?;
        self.rows += 1;
        Ok(())
    }

    pub fn rows(&self) -> u64 {
        self.rows
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.w.flush()
    }

    pub fn get_mut(&mut self) -> &mut W {
        &mut self.w
    }

    pub fn into_inner(self) -> W {
        self.w
    }
}

/// Controller parameters for the CSV's parameter columns (`max_control_eff`,
/// `max_current_slew_eff_raw_s`) when the run's controller config is not known: the headline
/// config's structure with those two values replaced (NaN = unknown). Only the CSV getters read
/// it; it is never used to run a controller.
pub fn fallback_params(max_control: f64, max_current_slew: f64) -> ControllerParams {
    let cfg = npid::config::Config::from_toml_str(
        include_str!("../../../config/headline.toml"),
        "config/headline.toml",
    )
    .expect("config/headline.toml is valid");
    let mut p = cfg.to_params();
    match &mut p.law {
        npid::Law::Npid(n) => n.max_control = max_control,
        npid::Law::Pid(n) => n.max_control = max_control,
    }
    p.deploy.max_current_slew = max_current_slew;
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_has_every_companion_column_and_rows_parse_back() {
        let p = fallback_params(0.05, 10.0);
        let mut csv = SampleCsv::new(Vec::new(), p, true, &["seq"]).unwrap();
        let s = Sample { t: 0.5, q: 2.4, ..Sample::default() };
        csv.row(&s, &Registers { present_current_raw: -3, ..Registers::default() }, &[Value::U(7)])
            .unwrap();
        let text = String::from_utf8(csv.into_inner()).unwrap();
        let log = npid::replay::Log::parse(&text).unwrap();
        for c in COMPANION_COLUMNS {
            assert!(log.columns.iter().any(|h| h == c), "missing {c}");
        }
        assert_eq!(log.rows.len(), 1);
        assert_eq!(log.rows[0][log.index("seq").unwrap()], 7.0);
        assert_eq!(log.rows[0][log.index("max_control_eff").unwrap()], 0.05);
        assert_eq!(log.rows[0][log.index("present_current_raw").unwrap()], -3.0);
    }

    #[test]
    fn companion_columns_match_the_published_log_when_present() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../shared/data/companion/data/best_results/raw/nuss_break_c12a_300.csv"
        );
        if let Ok(text) = std::fs::read_to_string(path) {
            let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
            assert_eq!(header, COMPANION_COLUMNS);
        }
    }
}
