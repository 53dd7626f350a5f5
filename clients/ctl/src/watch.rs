//! `npidctl watch`: a live view of error, current, zeta and loop jitter. On a terminal it redraws
//! one screen (plain ANSI, alternate screen) a few times a second and quits on `q` or Ctrl-C;
//! otherwise (or with `--lines`) it prints one line per joint per refresh.

use std::collections::VecDeque;
use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ipc::{Event, State, Timing};

use crate::cli::WatchArgs;
use crate::daemon::{mono_now_ns, Daemon, Liveness};
use crate::show::{ns, num, run_state_name, trip_name};
use crate::Failure;

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// SIGINT/SIGTERM end the loop (so the terminal is restored and the node dropped cleanly).
fn install_signals() {
    let h = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, h);
        libc::signal(libc::SIGTERM, h);
    }
}

/// Puts the terminal in non-canonical, no-echo, non-blocking-read mode and the screen in the
/// alternate buffer; restores both on drop.
struct Terminal {
    saved: Option<libc::termios>,
}

impl Terminal {
    fn enter(keys: bool) -> Terminal {
        let mut saved = None;
        if keys {
            // SAFETY: plain termios calls on fd 0, which is a terminal (checked by the caller).
            unsafe {
                let mut t: libc::termios = std::mem::zeroed();
                if libc::tcgetattr(0, &mut t) == 0 {
                    saved = Some(t);
                    t.c_lflag &= !(libc::ICANON | libc::ECHO);
                    t.c_cc[libc::VMIN] = 0;
                    t.c_cc[libc::VTIME] = 0;
                    libc::tcsetattr(0, libc::TCSANOW, &t);
                }
            }
        }
        let mut out = std::io::stdout();
        let _ = out.write_all(b"\x1b[?1049h\x1b[?25l\x1b[H\x1b[2J");
        let _ = out.flush();
        Terminal { saved }
    }

    /// True when `q` (or `Q`) was typed.
    fn quit_key(&self) -> bool {
        if self.saved.is_none() {
            return false;
        }
        let mut buf = [0u8; 32];
        // SAFETY: reads at most buf.len() bytes into buf; VMIN=VTIME=0 makes it non-blocking.
        let n = unsafe { libc::read(0, buf.as_mut_ptr().cast(), buf.len()) };
        n > 0 && buf[..n as usize].iter().any(|&b| b == b'q' || b == b'Q' || b == 3)
    }
}

impl Drop for Terminal {
    fn drop(&mut self) {
        let mut out = std::io::stdout();
        let _ = out.write_all(b"\x1b[?25h\x1b[?1049l");
        let _ = out.flush();
        if let Some(t) = self.saved {
            // SAFETY: restores the attributes read in `enter`.
            unsafe { libc::tcsetattr(0, libc::TCSANOW, &t) };
        }
    }
}

/// A sample reduced to what the view shows.
#[derive(Debug, Clone, Copy)]
struct Point {
    t_mono_ns: u64,
    e_deg: f64,
    goal: i16,
    present: i16,
    lateness_ns: i64,
    saturated: bool,
}

/// One joint's view: the latest sample, the last second of samples, losses and a history of
/// |e| maxima (one per refresh) for the sparkline.
pub struct JointView {
    pub name: String,
    sub: ipc::StateSubscriber,
    latest: Option<State>,
    window: VecDeque<Point>,
    last_seq: Option<u64>,
    lost: u64,
    received: u64,
    spark: VecDeque<f64>,
    refresh_max: f64,
}

/// Statistics of the last second of samples.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WindowStats {
    pub n: usize,
    pub rate_hz: f64,
    pub e_max_deg: f64,
    pub e_rms_deg: f64,
    pub goal_max_abs: i16,
    pub present_max_abs: i16,
    pub lateness_max_ns: i64,
    pub saturated_frac: f64,
}

const WINDOW_NS: u64 = 1_000_000_000;
const SPARK_LEN: usize = 48;

impl JointView {
    fn new(name: String, sub: ipc::StateSubscriber) -> Self {
        JointView {
            name,
            sub,
            latest: None,
            window: VecDeque::new(),
            last_seq: None,
            lost: 0,
            received: 0,
            spark: VecDeque::new(),
            refresh_max: f64::NAN,
        }
    }

    fn drain(&mut self) {
        while let Ok(Some(s)) = self.sub.receive() {
            let s = *s.payload();
            self.push(s);
        }
    }

    fn push(&mut self, s: State) {
        if let Some(prev) = self.last_seq {
            if s.seq > prev + 1 {
                self.lost += s.seq - prev - 1;
            }
        }
        self.last_seq = Some(s.seq);
        self.received += 1;
        let e_deg = s.e_rad.to_degrees();
        if e_deg.is_finite() {
            self.refresh_max = if self.refresh_max.is_nan() {
                e_deg.abs()
            } else {
                self.refresh_max.max(e_deg.abs())
            };
        }
        self.window.push_back(Point {
            t_mono_ns: s.t_mono_ns,
            e_deg,
            goal: s.goal_current_register,
            present: s.present_current_raw,
            lateness_ns: s.wake_lateness_ns,
            saturated: s.saturated != 0,
        });
        while self.window.front().is_some_and(|p| p.t_mono_ns + WINDOW_NS < s.t_mono_ns) {
            self.window.pop_front();
        }
        self.latest = Some(s);
    }

    /// Closes one refresh period: its |e| maximum goes into the sparkline.
    fn tick(&mut self) {
        self.spark.push_back(self.refresh_max);
        while self.spark.len() > SPARK_LEN {
            self.spark.pop_front();
        }
        self.refresh_max = f64::NAN;
    }

    pub fn stats(&self) -> WindowStats {
        window_stats(self.window.iter().copied())
    }
}

fn window_stats(points: impl Iterator<Item = Point>) -> WindowStats {
    let pts: Vec<Point> = points.collect();
    let mut w = WindowStats {
        n: pts.len(),
        e_max_deg: f64::NAN,
        e_rms_deg: f64::NAN,
        ..WindowStats::default()
    };
    if pts.is_empty() {
        return w;
    }
    let finite: Vec<f64> = pts.iter().map(|p| p.e_deg).filter(|e| e.is_finite()).collect();
    if !finite.is_empty() {
        w.e_max_deg = finite.iter().fold(0.0f64, |m, e| m.max(e.abs()));
        w.e_rms_deg = (finite.iter().map(|e| e * e).sum::<f64>() / finite.len() as f64).sqrt();
    }
    w.goal_max_abs = pts.iter().map(|p| p.goal.saturating_abs()).max().unwrap_or(0);
    w.present_max_abs = pts.iter().map(|p| p.present.saturating_abs()).max().unwrap_or(0);
    w.lateness_max_ns = pts.iter().map(|p| p.lateness_ns).max().unwrap_or(0);
    w.saturated_frac = pts.iter().filter(|p| p.saturated).count() as f64 / pts.len() as f64;
    let span = pts[pts.len() - 1].t_mono_ns.saturating_sub(pts[0].t_mono_ns) as f64 * 1e-9;
    w.rate_hz = if span > 0.0 { (pts.len() - 1) as f64 / span } else { 0.0 };
    w
}

/// A sparkline of non-negative values scaled to their maximum ("·" for a refresh with no data).
pub fn sparkline(values: impl IntoIterator<Item = f64>) -> String {
    const BARS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];
    let v: Vec<f64> = values.into_iter().collect();
    let max = v.iter().copied().filter(|x| x.is_finite()).fold(0.0f64, f64::max);
    v.iter()
        .map(|&x| {
            if !x.is_finite() {
                '·'
            } else if max <= 0.0 {
                BARS[0]
            } else {
                BARS[((x / max) * 7.0).round().clamp(0.0, 7.0) as usize]
            }
        })
        .collect()
}

struct View {
    prefix: String,
    joints: Vec<JointView>,
    timing: Option<Timing>,
    events: VecDeque<Event>,
    liveness: Liveness,
}

impl View {
    fn screen(&self, now: Instant, now_mono: u64) -> Vec<String> {
        let mut l = Vec::new();
        let live = self.liveness.verdict(now);
        let beat = self
            .liveness
            .age(now)
            .map_or_else(String::new, |d| format!(" (heartbeat {} ago)", ns(d.as_nanos() as i64)));
        l.push(format!(
            "\x1b[1mnpidctl watch\x1b[0m [{}]  npidd {}{}   q quits",
            self.prefix,
            colour_live(live),
            beat
        ));
        for j in &self.joints {
            l.push(String::new());
            let Some(s) = j.latest else {
                l.push(format!("\x1b[1mjoint {}\x1b[0m: no sample yet", j.name));
                continue;
            };
            let w = j.stats();
            let mut head = format!(
                "\x1b[1mjoint {}\x1b[0m  {}  run {}  t_run {} s  seq {}  {:.1} Hz  lost {}",
                j.name,
                run_state_name(s.run_state),
                s.run_id,
                num(s.t_run_s, 2),
                s.seq,
                w.rate_hz,
                j.lost
            );
            if s.trip_reason != 0 {
                head.push_str(&format!("  \x1b[31mtrip {}\x1b[0m", trip_name(s.trip_reason)));
            }
            let age = now_mono.saturating_sub(s.t_mono_ns);
            if age > 500_000_000 {
                head.push_str(&format!("  \x1b[33mlast sample {} ago\x1b[0m", ns(age as i64)));
            }
            l.push(head);
            l.push(format!(
                "  error    e {:>8} deg   |e| max {:>7}  rms {:>7} (1 s)   q {} q_ref {}",
                num(s.e_rad.to_degrees(), 3),
                num(w.e_max_deg, 3),
                num(w.e_rms_deg, 3),
                num(s.q_rad.to_degrees(), 2),
                num(s.q_ref_rad.to_degrees(), 2)
            ));
            l.push(format!("  |e| max  {}", sparkline(j.spark.iter().copied())));
            l.push(format!(
                "  current  goal {:>5}  present {:>5}  (raw; max |goal| {} |present| {} in 1 s, saturated {:.0}%)",
                s.goal_current_register,
                s.present_current_raw,
                w.goal_max_abs,
                w.present_max_abs,
                w.saturated_frac * 100.0
            ));
            l.push(format!(
                "  zeta     {:>9}   |psi_hat| {}   u_cmd {}",
                num(s.zeta, 4),
                num(s.psi_hat_norm, 4),
                num(s.u_cmd, 4)
            ));
            l.push(format!(
                "  jitter   wake lateness {} (max {} in 1 s), cycle {}, bus {}",
                ns(s.wake_lateness_ns),
                ns(w.lateness_max_ns),
                ns(s.cycle_time_ns as i64),
                ns(s.bus_time_ns as i64)
            ));
        }
        l.push(String::new());
        match &self.timing {
            Some(t) => l.push(format!(
                "loop ({:.1} s window): lateness p50 {}  p99 {}  p99.9 {}  max {};  overruns {} of {} cycles",
                t.window_s,
                ns(t.lateness_p50_ns),
                ns(t.lateness_p99_ns),
                ns(t.lateness_p999_ns),
                ns(t.lateness_max_ns),
                t.overruns,
                t.cycles
            )),
            None => l.push("loop: no timing yet".into()),
        }
        if !self.events.is_empty() {
            l.push(String::new());
            l.push("recent events:".into());
            for e in self.events.iter().rev() {
                l.push(format!("  {}", event_line(e, now_mono)));
            }
        }
        l
    }

    fn lines(&self, now: Instant) -> Vec<String> {
        let live = self.liveness.verdict(now);
        let t = self.timing.as_ref();
        self.joints
            .iter()
            .map(|j| match j.latest {
                None => format!("joint={} sample=none daemon={live}", j.name),
                Some(s) => {
                    let w = j.stats();
                    format!(
                        "joint={} state={} run={} t_run_s={} e_deg={} e_max_deg={} goal={} present={} zeta={} lateness_max={} p99={} overruns={} lost={} daemon={live}",
                        j.name,
                        run_state_name(s.run_state),
                        s.run_id,
                        num(s.t_run_s, 2),
                        num(s.e_rad.to_degrees(), 3),
                        num(w.e_max_deg, 3),
                        s.goal_current_register,
                        s.present_current_raw,
                        num(s.zeta, 4),
                        ns(w.lateness_max_ns).replace(' ', ""),
                        t.map_or("-".into(), |t| ns(t.lateness_p99_ns).replace(' ', "")),
                        t.map_or(0, |t| t.overruns),
                        j.lost,
                    )
                }
            })
            .collect()
    }
}

fn colour_live(v: &str) -> String {
    match v {
        "alive" => format!("\x1b[32m{v}\x1b[0m"),
        "degraded" => format!("\x1b[33m{v}\x1b[0m"),
        _ => format!("\x1b[31m{v}\x1b[0m"),
    }
}

/// One event as a line, with its age.
pub fn event_line(e: &Event, now_mono: u64) -> String {
    let age = now_mono.saturating_sub(e.t_mono_ns) as f64 * 1e-9;
    let kind = e.kind().map_or_else(|k| format!("kind {k}"), |k| k.name().to_owned());
    let mut s = format!("{age:>7.1} s ago  {kind}");
    if e.run_id != 0 {
        s.push_str(&format!(" run {}", e.run_id));
    }
    // A reason of None is noise except on RunEnded, where it means a normal end.
    match e.reason_name() {
        Some("None") if e.kind() == Ok(ipc::EventKind::RunEnded) => s.push_str(" normal end"),
        Some("None") | None => {}
        Some(r) => s.push_str(&format!(" {r}")),
    }
    if e.value.is_finite() {
        s.push_str(&format!(" value {:.3}", e.value));
    }
    if !e.detail().is_empty() {
        s.push_str(&format!(": {}", e.detail()));
    }
    s
}

pub fn run(d: &Daemon, a: &WatchArgs) -> Result<(), Failure> {
    if !(a.interval > 0.0 && a.interval.is_finite()) {
        return Err(Failure::usage("--interval must be a positive number of seconds"));
    }
    let all = d.joints()?;
    if all.is_empty() {
        return Err(Failure::unreachable(format!(
            "npidd is not reachable under IPC prefix `{}` (no joint services); is it running with --ipc-prefix {}?",
            d.prefix, d.prefix
        )));
    }
    let names: Vec<String> = match &a.joint {
        Some(j) if all.contains(j) => vec![j.clone()],
        Some(j) => {
            return Err(Failure::usage(format!(
                "no joint `{j}` under `{}`; joints: {}",
                d.prefix,
                all.join(", ")
            )))
        }
        None => all,
    };
    let mut joints = Vec::new();
    for n in names {
        let sub = d.state(&n)?;
        joints.push(JointView::new(n, sub));
    }
    let timing = d.timing().ok();
    let events = d.events().ok();
    let hb = d.heartbeat().ok();
    let mut view = View {
        prefix: d.prefix.clone(),
        joints,
        timing: None,
        events: VecDeque::new(),
        liveness: Liveness::default(),
    };

    let tty = std::io::stdout().is_terminal() && !a.lines;
    install_signals();
    let term = tty.then(|| Terminal::enter(std::io::stdin().is_terminal()));
    let interval = Duration::from_secs_f64(a.interval);
    let start = Instant::now();
    let end = a.for_s.map(|s| start + Duration::from_secs_f64(s.max(0.0)));
    let mut next = start + interval;
    let mut out = std::io::stdout().lock();
    loop {
        // Drain often (the state queue holds about a second), draw once per interval.
        for j in &mut view.joints {
            j.drain();
        }
        if let Some(t) = &timing {
            while let Ok(Some(s)) = t.receive() {
                view.timing = Some(*s.payload());
            }
        }
        if let Some(ev) = &events {
            while let Ok(Some(e)) = ev.receive() {
                view.events.push_back(*e.payload());
                while view.events.len() > 6 {
                    view.events.pop_front();
                }
            }
        }
        if let Some(l) = &hb {
            view.liveness.poll(l);
        }
        let now = Instant::now();
        if now >= next {
            next += interval;
            if next < now {
                next = now + interval;
            }
            for j in &mut view.joints {
                j.tick();
            }
            let ok = if tty {
                let mut text = String::from("\x1b[H");
                for line in view.screen(now, mono_now_ns()) {
                    text.push_str(&line);
                    text.push_str("\x1b[K\n");
                }
                text.push_str("\x1b[J");
                out.write_all(text.as_bytes()).and_then(|_| out.flush()).is_ok()
            } else {
                let mut ok = true;
                for line in view.lines(now) {
                    ok &= writeln!(out, "{line}").is_ok();
                }
                ok && out.flush().is_ok()
            };
            if !ok {
                break; // stdout closed (e.g. piped into head)
            }
        }
        if STOP.load(Ordering::Relaxed)
            || term.as_ref().is_some_and(Terminal::quit_key)
            || end.is_some_and(|e| now >= e)
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(term);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(t_ms: u64, e: f64, goal: i16, lat: i64, sat: bool) -> Point {
        Point {
            t_mono_ns: t_ms * 1_000_000,
            e_deg: e,
            goal,
            present: goal / 2,
            lateness_ns: lat,
            saturated: sat,
        }
    }

    #[test]
    fn window_statistics() {
        let w = window_stats(
            [
                pt(0, 1.0, 10, 100, false),
                pt(100, -2.0, -20, 5000, true),
                pt(200, f64::NAN, 4, 200, false),
            ]
            .into_iter(),
        );
        assert_eq!(w.n, 3);
        assert_eq!(w.e_max_deg, 2.0);
        assert!((w.e_rms_deg - (2.5f64).sqrt()).abs() < 1e-12);
        assert_eq!((w.goal_max_abs, w.present_max_abs, w.lateness_max_ns), (20, 10, 5000));
        assert!((w.rate_hz - 10.0).abs() < 1e-9);
        assert!((w.saturated_frac - 1.0 / 3.0).abs() < 1e-12);
        let empty = window_stats(std::iter::empty());
        assert!(empty.e_max_deg.is_nan() && empty.n == 0);
    }

    #[test]
    fn sparklines_scale_to_their_maximum() {
        assert_eq!(sparkline([0.0, 0.5, 1.0, f64::NAN]), "▁▅█·");
        assert_eq!(sparkline([0.0, 0.0]), "▁▁");
        assert_eq!(sparkline([]), "");
    }

    #[test]
    fn an_event_line_has_age_kind_run_reason_and_detail() {
        let mut e = Event::new(ipc::EventKind::GuardTrip, 0, 4);
        e.t_mono_ns = 1_000_000_000;
        e.reason = ipc::TripReason::PositionGuard as u8;
        e.value = 1.75;
        ipc::write_text(&mut e.detail, "beyond 1.5 deg");
        let s = event_line(&e, 3_500_000_000);
        assert_eq!(s, "    2.5 s ago  GuardTrip run 4 PositionGuard value 1.750: beyond 1.5 deg");
    }
}
