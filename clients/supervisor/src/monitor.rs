//! Pure breach logic: one [`JointMonitor`] per joint re-checks every `State` sample against the
//! envelope and the timing thresholds, independently of the daemon's own guards. No I/O, no
//! clock: the caller passes the monotonic time, so every rule is unit-testable.

use std::collections::VecDeque;

use ipc::{RunState, State};

use crate::limits::{JointLimits, Thresholds};

/// What the supervisor found wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum BreachKind {
    /// |q - centre| > q_abs_guard_deg (+ slack when the centre is not known exactly).
    Position,
    /// |qd_f| > velocity_abs_max_rad_s.
    Velocity,
    /// |present current| > current_abs_max_raw.
    Current,
    /// |zeta| > zeta_abs_max.
    Zeta,
    /// A value the daemon must publish while running is NaN or infinite.
    NotFinite,
    /// At least `lateness_count` of the last `window` samples woke later than `lateness_ms`.
    Lateness,
    /// skipped_periods rose by at least `overrun_count` over the last `window` samples.
    Overruns,
    /// No new sample for `stale_periods` periods while a run was in progress.
    StaleStream,
}

impl BreachKind {
    pub const ALL: [BreachKind; 8] = [
        BreachKind::Position,
        BreachKind::Velocity,
        BreachKind::Current,
        BreachKind::Zeta,
        BreachKind::NotFinite,
        BreachKind::Lateness,
        BreachKind::Overruns,
        BreachKind::StaleStream,
    ];
    pub fn name(self) -> &'static str {
        match self {
            BreachKind::Position => "position",
            BreachKind::Velocity => "velocity",
            BreachKind::Current => "current",
            BreachKind::Zeta => "zeta",
            BreachKind::NotFinite => "not_finite",
            BreachKind::Lateness => "lateness",
            BreachKind::Overruns => "overruns",
            BreachKind::StaleStream => "stale_stream",
        }
    }
    /// Envelope breaches endanger the arm at once; timing ones do through the loop.
    pub fn is_envelope(self) -> bool {
        matches!(
            self,
            BreachKind::Position
                | BreachKind::Velocity
                | BreachKind::Current
                | BreachKind::Zeta
                | BreachKind::NotFinite
        )
    }
}

/// One finding, with the offending value and the limit in the limit's units.
#[derive(Debug, Clone, PartialEq)]
pub struct Breach {
    pub kind: BreachKind,
    pub joint: usize,
    pub value: f64,
    pub limit: f64,
    /// Run state of the sample that showed it (a Stop only makes sense while Running).
    pub run_state: Option<RunState>,
    pub run_id: u64,
    pub detail: String,
}

impl std::fmt::Display for Breach {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {} (value {:.4}, limit {:.4})",
            self.kind.name(),
            self.detail,
            self.value,
            self.limit
        )
    }
}

/// Per-joint stream statistics (for metrics).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StreamStats {
    pub samples: u64,
    /// Samples missed according to `seq` gaps.
    pub lost: u64,
    /// Daemon restarts seen as `seq` going backwards.
    pub resets: u64,
    /// Sum of skipped_periods increments seen.
    pub overruns: u64,
    pub bus_errors: u32,
    pub last_lateness_s: f64,
}

pub struct JointMonitor {
    pub index: usize,
    pub limits: JointLimits,
    last_seq: Option<u64>,
    last_sample_s: Option<f64>,
    last_run_state: Option<RunState>,
    last_run_id: u64,
    last_skipped: Option<u32>,
    /// Centre latched from the first sample of a run seen from its start (lock mode).
    run_centre: Option<(u64, f64)>,
    late: VecDeque<bool>,
    late_count: u32,
    overrun: VecDeque<u32>,
    overrun_sum: u64,
    /// Breaches currently raised: reported once on the rising edge.
    active: Vec<BreachKind>,
    pub stats: StreamStats,
}

impl JointMonitor {
    pub fn new(index: usize, limits: JointLimits) -> Self {
        JointMonitor {
            index,
            limits,
            last_seq: None,
            last_sample_s: None,
            last_run_state: None,
            last_run_id: 0,
            last_skipped: None,
            run_centre: None,
            late: VecDeque::new(),
            late_count: 0,
            overrun: VecDeque::new(),
            overrun_sum: 0,
            active: Vec::new(),
            stats: StreamStats::default(),
        }
    }

    pub fn last_run_state(&self) -> Option<RunState> {
        self.last_run_state
    }
    pub fn last_run_id(&self) -> u64 {
        self.last_run_id
    }
    pub fn last_sample_s(&self) -> Option<f64> {
        self.last_sample_s
    }
    pub fn last_seq(&self) -> Option<u64> {
        self.last_seq
    }

    /// The centre in use and the slack added to the position limit.
    pub fn centre(&self) -> (f64, f64) {
        match self.run_centre {
            Some((run, c)) if run == self.last_run_id => (c, 0.0),
            _ => (self.limits.centre_rad, self.limits.centre_slack_deg),
        }
    }

    fn reset_windows(&mut self) {
        self.late.clear();
        self.late_count = 0;
        self.overrun.clear();
        self.overrun_sum = 0;
        self.last_skipped = None;
        self.active.clear();
    }

    /// Checks one sample received at `now_s`; returns the breaches that just became active.
    pub fn on_sample(&mut self, s: &State, now_s: f64, th: &Thresholds) -> Vec<Breach> {
        // Sequence: gaps are lost samples; going backwards is a restarted daemon.
        if let Some(prev) = self.last_seq {
            if s.seq <= prev {
                self.stats.resets += 1;
                self.reset_windows();
                self.run_centre = None;
            } else if s.seq > prev + 1 {
                self.stats.lost += s.seq - prev - 1;
            }
        }
        self.last_seq = Some(s.seq);
        self.last_sample_s = Some(now_s);
        self.stats.samples += 1;
        self.stats.bus_errors = s.bus_errors;
        self.stats.last_lateness_s = s.wake_lateness_ns as f64 * 1e-9;
        let rs = s.run_state().ok();
        if s.run_id != self.last_run_id {
            // A new run: the envelope latches reset.
            self.active.retain(|k| !k.is_envelope());
        }
        self.last_run_state = rs;
        self.last_run_id = s.run_id;
        let running = rs == Some(RunState::Running);

        let mut found: Vec<(BreachKind, f64, f64, String)> = Vec::new();

        // Lock-mode centre: the controller latches q at the first step of the run.
        if running
            && self.limits.centre_from_run_start
            && s.t_run_s.is_finite()
            && s.t_run_s <= 1.5 * th.period_s
            && s.q_rad.is_finite()
            && self.run_centre.map(|(r, _)| r) != Some(s.run_id)
        {
            self.run_centre = Some((s.run_id, s.q_rad));
        }

        if running {
            let l = &self.limits;
            for (name, v) in [
                ("q_rad", s.q_rad),
                ("q_ref_rad", s.q_ref_rad),
                ("e_rad", s.e_rad),
                ("u_cmd", s.u_cmd),
            ] {
                if !v.is_finite() {
                    found.push((
                        BreachKind::NotFinite,
                        v,
                        0.0,
                        format!("{name} = {v} while running"),
                    ));
                    break;
                }
            }
            if let Some(g) = l.q_abs_guard_deg {
                let (c, slack) = self.centre();
                let d = (s.q_rad - c).to_degrees().abs();
                if d > g + slack {
                    found.push((BreachKind::Position, d, g + slack, format!("|q - centre| = {d:.2} deg > q_abs_guard_deg {g} (+{slack} slack), centre {:.2} deg", c.to_degrees())));
                }
            }
            if let Some(vmax) = l.velocity_abs_max_rad_s {
                let qd = if s.qd_f_rad_s.is_finite() { s.qd_f_rad_s } else { s.qd_raw_rad_s };
                if !qd.is_finite() {
                    found.push((
                        BreachKind::NotFinite,
                        qd,
                        vmax,
                        "qd_f_rad_s and qd_raw_rad_s are not finite while running".into(),
                    ));
                } else if qd.abs() > vmax {
                    found.push((
                        BreachKind::Velocity,
                        qd.abs(),
                        vmax,
                        format!("|qd| = {:.3} rad/s > velocity_abs_max_rad_s {vmax}", qd.abs()),
                    ));
                }
            }
            if let Some(imax) = l.current_abs_max_raw {
                let i = (s.present_current_raw as f64).abs();
                if i > imax {
                    found.push((
                        BreachKind::Current,
                        i,
                        imax,
                        format!("|present current| = {i} raw > current_abs_max_raw {imax}"),
                    ));
                }
            }
            if let Some(zmax) = l.zeta_abs_max {
                if !s.zeta.is_finite() {
                    found.push((
                        BreachKind::NotFinite,
                        s.zeta,
                        zmax,
                        format!("zeta = {} while running with a zeta guard", s.zeta),
                    ));
                } else if s.zeta.abs() > zmax {
                    found.push((
                        BreachKind::Zeta,
                        s.zeta.abs(),
                        zmax,
                        format!("|zeta| = {:.3} > zeta_abs_max {zmax}", s.zeta.abs()),
                    ));
                }
            }
        }

        // Timing, over a sliding window of samples (whatever the run state).
        let w = th.window.max(1) as usize;
        let late = s.wake_lateness_ns as f64 * 1e-6 > th.lateness_ms;
        self.late.push_back(late);
        self.late_count += late as u32;
        if self.late.len() > w {
            self.late_count -= self.late.pop_front().unwrap_or(false) as u32;
        }
        if self.late_count >= th.lateness_count {
            found.push((
                BreachKind::Lateness,
                self.late_count as f64,
                th.lateness_count as f64,
                format!(
                    "{} of the last {} samples woke more than {} ms late (now {:.3} ms)",
                    self.late_count,
                    self.late.len(),
                    th.lateness_ms,
                    s.wake_lateness_ns as f64 * 1e-6
                ),
            ));
        }
        let inc = match self.last_skipped {
            Some(p) if s.skipped_periods >= p => s.skipped_periods - p,
            _ => 0,
        };
        self.last_skipped = Some(s.skipped_periods);
        self.stats.overruns += inc as u64;
        self.overrun.push_back(inc);
        self.overrun_sum += inc as u64;
        if self.overrun.len() > w {
            self.overrun_sum -= self.overrun.pop_front().unwrap_or(0) as u64;
        }
        if self.overrun_sum >= th.overrun_count as u64 {
            found.push((
                BreachKind::Overruns,
                self.overrun_sum as f64,
                th.overrun_count as f64,
                format!(
                    "{} periods skipped in the last {} samples",
                    self.overrun_sum,
                    self.overrun.len()
                ),
            ));
        }

        // The stream is alive again.
        let stale_cleared = true;
        let mut out = Vec::new();
        let now_active: Vec<BreachKind> = found.iter().map(|f| f.0).collect();
        for (kind, value, limit, detail) in found {
            if !self.active.contains(&kind) && !out.iter().any(|b: &Breach| b.kind == kind) {
                out.push(Breach {
                    kind,
                    joint: self.index,
                    value,
                    limit,
                    run_state: rs,
                    run_id: s.run_id,
                    detail,
                });
            }
        }
        // Latches: envelope breaches stay latched for the run (one Stop per run); timing ones and
        // the stale stream re-arm as soon as they clear.
        let keep_envelope: Vec<BreachKind> =
            self.active.iter().copied().filter(|k| k.is_envelope()).collect();
        self.active = keep_envelope;
        for k in now_active {
            if !self.active.contains(&k) {
                self.active.push(k);
            }
        }
        if stale_cleared {
            self.active.retain(|k| *k != BreachKind::StaleStream);
        }
        out
    }

    /// Checks the stream's freshness at `now_s`: a run in progress with no sample for
    /// `stale_periods` periods.
    pub fn check_stale(&mut self, now_s: f64, th: &Thresholds) -> Option<Breach> {
        let last = self.last_sample_s?;
        let age = now_s - last;
        let limit = th.stale_periods as f64 * th.period_s;
        if age <= limit
            || self.last_run_state != Some(RunState::Running)
            || self.active.contains(&BreachKind::StaleStream)
        {
            return None;
        }
        self.active.push(BreachKind::StaleStream);
        Some(Breach {
            kind: BreachKind::StaleStream,
            joint: self.index,
            value: age,
            limit,
            run_state: self.last_run_state,
            run_id: self.last_run_id,
            detail: format!(
                "no new sample for {:.0} ms ({} periods of {:.1} ms) during run {}",
                age * 1e3,
                th.stale_periods,
                th.period_s * 1e3,
                self.last_run_id
            ),
        })
    }

    /// Age of the newest sample, s (None before the first).
    pub fn age(&self, now_s: f64) -> Option<f64> {
        self.last_sample_s.map(|t| now_s - t)
    }
}
