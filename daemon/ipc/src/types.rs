//! Message types of the contract. Every type is `#[repr(C)]`, fixed-size, pointer-free and
//! `ZeroCopySend` with an explicit, versioned `type_name`. Enumerations travel as plain integers
//! (`u8`/`u16`) so that any byte pattern a foreign writer puts in shared memory is still a valid
//! value of the field; the typed enums below convert with `TryFrom` and `name()`/`from_name()`.
//!
//! Versioning rule: any change to a type's layout or meaning (field added, removed, reordered,
//! retyped, or an enum value renumbered) bumps the version in its `type_name` (`.v1` -> `.v2`).
//! iceoryx2 refuses to connect ports whose type name, size or alignment differ, so an old client
//! fails loudly at open instead of misreading memory. Adding a new enum value at the end is not a
//! layout change, but still bump the version if old readers would misinterpret it.

use core::fmt;
use iceoryx2::prelude::ZeroCopySend;

/// Length of the fixed UTF-8 text fields (`detail`). NUL-padded; not necessarily NUL-terminated.
pub const DETAIL_LEN: usize = 240;
/// Maximum number of (key, value) pairs in one [`ControlRequest`].
pub const MAX_PARAMS: usize = 32;
/// `joint` value meaning "every joint" in requests.
pub const ALL_JOINTS: u8 = 0xFF;

/// Defines a `#[repr(uN)]` enum with `TryFrom<uN>`, `From<Enum> for uN`, `name()`, `from_name()`
/// and `ALL`. Names are the Rust variant names; the Python mirror uses the same strings.
macro_rules! wire_enum {
    ($(#[$m:meta])* $name:ident : $repr:ty { $($(#[$vm:meta])* $var:ident = $val:expr),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr($repr)]
        pub enum $name { $($(#[$vm])* $var = $val),+ }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$var),+];
            /// The variant's name as used on the wire by text clients (JSON, Python).
            pub const fn name(self) -> &'static str {
                match self { $($name::$var => stringify!($var)),+ }
            }
            /// Inverse of [`Self::name`] (exact match).
            pub fn from_name(s: &str) -> Option<Self> {
                match s { $(stringify!($var) => Some($name::$var),)+ _ => None }
            }
            /// The integer carried in messages.
            pub const fn raw(self) -> $repr { self as $repr }
        }
        impl TryFrom<$repr> for $name {
            type Error = $repr;
            fn try_from(v: $repr) -> Result<Self, $repr> {
                match v { $(x if x == $val => Ok($name::$var),)+ other => Err(other) }
            }
        }
        impl From<$name> for $repr {
            fn from(v: $name) -> $repr { v as $repr }
        }
        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result { f.write_str(self.name()) }
        }
    };
}

wire_enum! {
    /// Run lifecycle: Idle -> Armed -> Running -> Stopped | Tripped.
    RunState: u8 { Idle = 0, Armed = 1, Running = 2, Stopped = 3, Tripped = 4 }
}

wire_enum! {
    /// Why a guard tripped (also: why a run ended, `None` = ended normally).
    TripReason: u8 {
        None = 0,
        PositionGuard = 1,
        VelocityGuard = 2,
        CurrentGuard = 3,
        ZetaGuard = 4,
        Overrun = 5,
        BusErrors = 6,
        DeviceAlert = 7,
        Supervisor = 8,
        NotFinite = 9,
        SetpointGuard = 10,
        TemperatureGuard = 11,
        VoltageGuard = 12,
        Watchdog = 13,
        Shutdown = 14,
    }
}

wire_enum! {
    /// The bus as npidd sees it ([`State::link`]).
    LinkState: u8 {
        /// Transactions succeed.
        Up = 0,
        /// An outage: the port is closed or the devices do not answer; npidd reopens it with
        /// backoff, re-identifies every joint and re-verifies the safe state.
        Down = 1,
    }
}

wire_enum! {
    /// Whether a joint's safe state was read back from the device ([`State::safe`]).
    SafeCheck: u8 {
        /// The joint is armed or running (not meant to be in the safe state), or not yet checked.
        NotApplicable = 0,
        /// Written and read back: Torque Enable, Goal Current, Bus Watchdog (and mode) as intended.
        Verified = 1,
        /// The read-back disagreed or the device did not answer; npidd keeps retrying.
        Unverified = 2,
    }
}

wire_enum! {
    /// Kind of a [`ControlRequest`].
    ControlKind: u8 {
        Status = 0, StartRun = 1, Stop = 2, Arm = 3, Disarm = 4, SetParams = 5, ClearTrip = 6,
    }
}

wire_enum! {
    /// Why a [`ControlRequest`] was refused (`None` when `ok == 1`).
    RefusalReason: u8 {
        None = 0,
        NotArmed = 1,
        Tripped = 2,
        Running = 3,
        NotRunning = 4,
        OutOfEnvelope = 5,
        NotFinite = 6,
        UnknownKey = 7,
        BusDown = 8,
        BadRequest = 9,
        UnknownJoint = 10,
        HardwareError = 11,
        Busy = 12,
        Internal = 13,
    }
}

wire_enum! {
    /// Reference shape of a run ([`ReferenceSpec::shape`]). `Config` = the joint's configured one.
    ReferenceShape: u8 { Config = 0, Sine = 1, Step = 2, Hold = 3, External = 4 }
}

wire_enum! {
    /// Kind of an [`Event`].
    EventKind: u8 {
        RunStarted = 0,
        RunEnded = 1,
        GuardTrip = 2,
        OverrunBurst = 3,
        BusFault = 4,
        BusRecovered = 5,
        ClientCommand = 6,
        DaemonStarted = 7,
        DaemonStopping = 8,
        TripCleared = 9,
        ParamsChanged = 10,
        SetpointRefused = 11,
        /// While idle, stopped or tripped the device's Torque Enable, Goal Current or Bus
        /// Watchdog was changed by someone else; npidd made it safe again. `value` = the value read.
        ForeignWrite = 12,
        /// The joint moved while it was in the safe state (by hand, gravity, or a foreign
        /// master); `value` = Present Velocity in rad/s.
        UnexpectedMotion = 13,
        /// The safe state could not be verified on a joint (the text says why); retried.
        SafeStateUnverified = 14,
        /// The safe state was read back as intended (after an earlier failure or an outage).
        SafeStateVerified = 15,
        /// Another process has the bus device open (the text names its pid and command).
        ForeignOpener = 16,
        /// The bus went away (port closed, I/O error, or no answer); `value` = failed cycles.
        BusLost = 17,
    }
}

wire_enum! {
    /// Tunable controller, deployment and guard parameters, by their config (paper) names.
    /// Id 0 is reserved (never valid). Append new keys; never renumber.
    ParamKey: u16 {
        GammaLink = 1,
        KDelta = 2,
        Zeta0 = 3,
        ZetaLeak = 4,
        ZetaSoft = 5,
        TailKd = 6,
        TailErrThreshDeg = 7,
        TailErrFullDeg = 8,
        FricCoulomb = 9,
        FricVelScale = 10,
        Alpha = 11,
        GammaAdapt = 12,
        SigmaMod = 13,
        RbfWidth = 14,
        MaxControl = 15,
        TorqueToCurrent = 16,
        ControlOutputScale = 17,
        CommandSign = 18,
        CurrentBiasRaw = 19,
        MaxCurrentRaw = 20,
        MaxCurrentSlew = 21,
        PredictHorizonSec = 22,
        QdLpfAlpha = 23,
        MaxAbsEDot = 24,
        IntegralLimit = 25,
        QAbsGuardDeg = 26,
        /// The PID baselines' gains (`[pid]`; absent = matched to the NPID at zeta0).
        Kp = 27,
        Ki = 28,
        Kd = 29,
        Kf = 30,
        Vf = 31,
    }
}

impl ParamKey {
    /// The snake_case name used in TOML configs and by the paper (`gamma_link`, ...).
    pub const fn key(self) -> &'static str {
        use ParamKey::*;
        match self {
            GammaLink => "gamma_link",
            KDelta => "k_delta",
            Zeta0 => "zeta0",
            ZetaLeak => "zeta_leak",
            ZetaSoft => "zeta_soft",
            TailKd => "tail_kd",
            TailErrThreshDeg => "tail_err_thresh_deg",
            TailErrFullDeg => "tail_err_full_deg",
            FricCoulomb => "fric_coulomb",
            FricVelScale => "fric_vel_scale",
            Alpha => "alpha",
            GammaAdapt => "gamma_adapt",
            SigmaMod => "sigma_mod",
            RbfWidth => "rbf_width",
            MaxControl => "max_control",
            TorqueToCurrent => "torque_to_current",
            ControlOutputScale => "control_output_scale",
            CommandSign => "command_sign",
            CurrentBiasRaw => "current_bias_raw",
            MaxCurrentRaw => "max_current_raw",
            MaxCurrentSlew => "max_current_slew",
            PredictHorizonSec => "predict_horizon_sec",
            QdLpfAlpha => "qd_lpf_alpha",
            MaxAbsEDot => "max_abs_e_dot",
            IntegralLimit => "integral_limit",
            QAbsGuardDeg => "q_abs_guard_deg",
            Kp => "kp",
            Ki => "ki",
            Kd => "kd",
            Kf => "kf",
            Vf => "vf",
        }
    }
    /// Inverse of [`Self::key`].
    pub fn from_key(s: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|k| k.key() == s)
    }
}

// ------------------------------------------------------------------------------------------------
// Fixed text
// ------------------------------------------------------------------------------------------------

/// Writes `s` into a NUL-padded fixed buffer, truncated at a UTF-8 boundary. No allocation.
pub fn write_text(buf: &mut [u8; DETAIL_LEN], s: &str) {
    let mut n = s.len().min(DETAIL_LEN);
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    buf[..n].copy_from_slice(&s.as_bytes()[..n]);
    buf[n..].fill(0);
}

/// Reads a NUL-padded fixed buffer: the text up to the first NUL, cut at the last valid UTF-8.
pub fn read_text(buf: &[u8; DETAIL_LEN]) -> &str {
    let end = buf.iter().position(|&b| b == 0).unwrap_or(DETAIL_LEN);
    match core::str::from_utf8(&buf[..end]) {
        Ok(s) => s,
        Err(e) => core::str::from_utf8(&buf[..e.valid_up_to()]).unwrap_or(""),
    }
}

/// `core::fmt::Write` into a fixed text buffer, for formatting a detail without allocating
/// (usable on the RT thread): `write!(TextWriter::new(&mut ev.detail), "q={q:.3}")`.
/// Output beyond the buffer is dropped silently.
pub struct TextWriter<'a> {
    buf: &'a mut [u8; DETAIL_LEN],
    len: usize,
}

impl<'a> TextWriter<'a> {
    /// Clears `buf` and starts writing at its beginning.
    pub fn new(buf: &'a mut [u8; DETAIL_LEN]) -> Self {
        buf.fill(0);
        Self { buf, len: 0 }
    }
}

impl fmt::Write for TextWriter<'_> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let room = DETAIL_LEN - self.len;
        let mut n = s.len().min(room);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        self.buf[self.len..self.len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len += n;
        Ok(())
    }
}

// ------------------------------------------------------------------------------------------------
// State
// ------------------------------------------------------------------------------------------------

/// One sample per control cycle per joint, on `<prefix>/joint/<joint>/state`.
///
/// Fields are ordered by alignment (8, 4, 2, 1 bytes) so that the layout has no padding at all;
/// see the size assertion below. Values a control law does not produce are NaN.
/// Angles in rad, velocities in rad/s, currents in register units (raw) unless named otherwise.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("npid::State.v2")]
pub struct State {
    /// Per joint, +1 per published cycle; a gap means the subscriber lost samples.
    pub seq: u64,
    /// Id of the current run (0 = no run yet).
    pub run_id: u64,
    /// CLOCK_MONOTONIC at the cycle's wake, in ns.
    pub t_mono_ns: u64,
    /// Controller time since the run started, s.
    pub t_run_s: f64,
    pub q_ref_rad: f64,
    pub qd_ref_rad_s: f64,
    pub q_rad: f64,
    pub qd_raw_rad_s: f64,
    pub qd_f_rad_s: f64,
    pub e_rad: f64,
    pub e_dot_rad_s: f64,
    pub e_int: f64,
    pub psi: f64,
    pub psi_dot: f64,
    pub kappa_delta: f64,
    pub nussbaum_n: f64,
    pub zeta: f64,
    pub zeta_dot: f64,
    pub psi_hat_norm: f64,
    /// Control before saturation.
    pub u_raw: f64,
    pub u_cmd: f64,
    pub u_aux: f64,
    pub u_fric: f64,
    pub tail_activation: f64,
    pub current_from_u_raw: f64,
    /// Unrounded slew-limiter state (the logs' goal_current_raw).
    pub goal_current_raw: f64,
    /// Wake time minus deadline, ns (may be negative on an early wake).
    pub wake_lateness_ns: i64,
    /// Wake to State handed to IPC, ns.
    pub cycle_time_ns: u64,
    /// Duration of this cycle's bus transactions, ns.
    pub bus_time_ns: u64,
    pub present_velocity_raw: i32,
    pub present_position_raw: i32,
    /// Cumulative count of skipped periods (overruns) since the daemon started.
    pub skipped_periods: u32,
    /// Cumulative count of bus errors since the daemon started.
    pub bus_errors: u32,
    /// The integer written to Goal Current this cycle.
    pub goal_current_register: i16,
    pub present_current_raw: i16,
    /// 1 when the current clamp or slew limit was active this cycle.
    pub saturated: u8,
    /// [`RunState`] as u8.
    pub run_state: u8,
    /// [`TripReason`] as u8.
    pub trip_reason: u8,
    /// The device's Alert bit (status Error byte 0x80) this cycle.
    pub alert: u8,
    /// Goal Current as last read from the device (idle watch every cycle while not driven;
    /// the safe state's read-back), not what npidd wrote.
    pub device_goal_current: i16,
    /// Torque Enable as last read from the device (as `device_goal_current`).
    pub device_torque_enable: u8,
    /// Bus Watchdog register as last read from the device (0xFF = expired).
    pub device_bus_watchdog: u8,
    /// [`LinkState`] as u8.
    pub link: u8,
    /// [`SafeCheck`] as u8.
    pub safe: u8,
    pub _reserved: [u8; 2],
}

const _: () = assert!(core::mem::size_of::<State>() == 264);
const _: () = assert!(core::mem::align_of::<State>() == 8);

impl Default for State {
    /// Counters zero, every f64 NaN, `run_state` Idle, `trip_reason` None.
    fn default() -> Self {
        let n = f64::NAN;
        State {
            seq: 0,
            run_id: 0,
            t_mono_ns: 0,
            t_run_s: n,
            q_ref_rad: n,
            qd_ref_rad_s: n,
            q_rad: n,
            qd_raw_rad_s: n,
            qd_f_rad_s: n,
            e_rad: n,
            e_dot_rad_s: n,
            e_int: n,
            psi: n,
            psi_dot: n,
            kappa_delta: n,
            nussbaum_n: n,
            zeta: n,
            zeta_dot: n,
            psi_hat_norm: n,
            u_raw: n,
            u_cmd: n,
            u_aux: n,
            u_fric: n,
            tail_activation: n,
            current_from_u_raw: n,
            goal_current_raw: n,
            wake_lateness_ns: 0,
            cycle_time_ns: 0,
            bus_time_ns: 0,
            present_velocity_raw: 0,
            present_position_raw: 0,
            skipped_periods: 0,
            bus_errors: 0,
            goal_current_register: 0,
            present_current_raw: 0,
            saturated: 0,
            run_state: RunState::Idle as u8,
            trip_reason: TripReason::None as u8,
            alert: 0,
            device_goal_current: 0,
            device_torque_enable: 0,
            device_bus_watchdog: 0,
            link: LinkState::Up as u8,
            safe: SafeCheck::NotApplicable as u8,
            _reserved: [0; 2],
        }
    }
}

impl State {
    /// Typed `run_state` (Err with the raw byte when it is not a known value).
    pub fn run_state(&self) -> Result<RunState, u8> {
        RunState::try_from(self.run_state)
    }
    /// Typed `trip_reason`.
    pub fn trip_reason(&self) -> Result<TripReason, u8> {
        TripReason::try_from(self.trip_reason)
    }
    /// Typed `link`.
    pub fn link(&self) -> Result<LinkState, u8> {
        LinkState::try_from(self.link)
    }
    /// Typed `safe`.
    pub fn safe(&self) -> Result<SafeCheck, u8> {
        SafeCheck::try_from(self.safe)
    }
}

// ------------------------------------------------------------------------------------------------
// Setpoint
// ------------------------------------------------------------------------------------------------

/// External reference for a joint whose run uses [`ReferenceShape::External`], on
/// `<prefix>/joint/<joint>/setpoint`. Validated against the envelope; a refused setpoint
/// produces an [`EventKind::SetpointRefused`] event, it is never clamped.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("npid::Setpoint.v1")]
pub struct Setpoint {
    pub seq: u64,
    pub q_ref_rad: f64,
    pub qd_ref_rad_s: f64,
}

const _: () = assert!(core::mem::size_of::<Setpoint>() == 24);
const _: () = assert!(core::mem::align_of::<Setpoint>() == 8);

impl Default for Setpoint {
    fn default() -> Self {
        Setpoint { seq: 0, q_ref_rad: f64::NAN, qd_ref_rad_s: 0.0 }
    }
}

// ------------------------------------------------------------------------------------------------
// Control request-response
// ------------------------------------------------------------------------------------------------

/// One parameter override: `key` is a [`ParamKey`] id.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("npid::ParamValue.v1")]
pub struct ParamValue {
    pub key: u16,
    pub _reserved: [u8; 6],
    pub value: f64,
}

const _: () = assert!(core::mem::size_of::<ParamValue>() == 16);

impl ParamValue {
    pub const EMPTY: ParamValue = ParamValue { key: 0, _reserved: [0; 6], value: 0.0 };
    pub fn new(key: ParamKey, value: f64) -> Self {
        ParamValue { key: key as u16, _reserved: [0; 6], value }
    }
}

/// The reference of a run. NaN in a numeric field means "the configured value".
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("npid::ReferenceSpec.v1")]
pub struct ReferenceSpec {
    /// [`ReferenceShape`] as u8.
    pub shape: u8,
    pub _reserved: [u8; 7],
    /// Centre of the motion, deg (the paper's start_center_deg).
    pub center_deg: f64,
    pub amplitude_deg: f64,
    pub frequency_hz: f64,
    /// Step size for [`ReferenceShape::Step`], deg.
    pub step_deg: f64,
    /// Time of the step after run start, s.
    pub step_time_s: f64,
    /// Run duration, s (0 or NaN = configured; +inf = until stopped).
    pub duration_s: f64,
    pub soft_start_s: f64,
}

const _: () = assert!(core::mem::size_of::<ReferenceSpec>() == 64);

impl Default for ReferenceSpec {
    /// The configured reference: shape `Config`, every number NaN.
    fn default() -> Self {
        let n = f64::NAN;
        ReferenceSpec {
            shape: ReferenceShape::Config as u8,
            _reserved: [0; 7],
            center_deg: n,
            amplitude_deg: n,
            frequency_hz: n,
            step_deg: n,
            step_time_s: n,
            duration_s: n,
            soft_start_s: n,
        }
    }
}

/// A command on `<prefix>/control` (tagged union: `kind` says which payload fields matter).
///
/// - `Status`: none. `Arm`, `Disarm`, `Stop`, `ClearTrip`: `joint` only.
/// - `StartRun`: `reference` and optionally `params[..param_count]` (overrides for this run).
/// - `SetParams`: `params[..param_count]`, applied at the next cycle boundary if all are valid,
///   refused as a whole otherwise.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("npid::ControlRequest.v1")]
pub struct ControlRequest {
    /// Chosen by the client, echoed in the response.
    pub request_id: u64,
    pub reference: ReferenceSpec,
    pub params: [ParamValue; MAX_PARAMS],
    /// [`ControlKind`] as u8.
    pub kind: u8,
    /// Joint index in the daemon config order, or [`ALL_JOINTS`].
    pub joint: u8,
    /// Number of valid entries in `params`.
    pub param_count: u8,
    pub _reserved: [u8; 5],
}

const _: () = assert!(core::mem::size_of::<ControlRequest>() == 8 + 64 + 16 * MAX_PARAMS + 8);
const _: () = assert!(core::mem::align_of::<ControlRequest>() == 8);

impl ControlRequest {
    /// A request of `kind` for every joint with no payload.
    pub fn new(kind: ControlKind, request_id: u64) -> Self {
        ControlRequest {
            request_id,
            reference: ReferenceSpec::default(),
            params: [ParamValue::EMPTY; MAX_PARAMS],
            kind: kind as u8,
            joint: ALL_JOINTS,
            param_count: 0,
            _reserved: [0; 5],
        }
    }
    /// A StartRun with the given reference.
    pub fn start_run(request_id: u64, reference: ReferenceSpec) -> Self {
        ControlRequest { reference, ..Self::new(ControlKind::StartRun, request_id) }
    }
    /// Appends a parameter; Err when `MAX_PARAMS` are already set.
    pub fn push_param(&mut self, key: ParamKey, value: f64) -> Result<(), ParamValue> {
        let pv = ParamValue::new(key, value);
        let i = self.param_count as usize;
        if i >= MAX_PARAMS {
            return Err(pv);
        }
        self.params[i] = pv;
        self.param_count += 1;
        Ok(())
    }
    /// The valid parameter entries (`param_count` clamped to `MAX_PARAMS`).
    pub fn params(&self) -> &[ParamValue] {
        &self.params[..(self.param_count as usize).min(MAX_PARAMS)]
    }
    pub fn kind(&self) -> Result<ControlKind, u8> {
        ControlKind::try_from(self.kind)
    }
}

/// The daemon's reply to a [`ControlRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("npid::ControlResponse.v2")]
pub struct ControlResponse {
    pub request_id: u64,
    /// The current (or just started) run's id; 0 if none.
    pub run_id: u64,
    /// 1 accepted, 0 refused.
    pub ok: u8,
    /// [`RefusalReason`] as u8 (None when ok).
    pub refusal: u8,
    /// [`RunState`] after handling the request.
    pub run_state: u8,
    /// [`TripReason`] currently latched (None if not tripped).
    pub trip_reason: u8,
    pub _reserved: [u8; 4],
    /// Human-readable UTF-8, NUL-padded (e.g. "k_delta=NaN is not finite").
    pub detail: [u8; DETAIL_LEN],
}

const _: () = assert!(core::mem::size_of::<ControlResponse>() == 24 + DETAIL_LEN);
const _: () = assert!(core::mem::align_of::<ControlResponse>() == 8);

impl ControlResponse {
    pub fn accepted(request_id: u64, run_state: RunState, run_id: u64) -> Self {
        ControlResponse {
            request_id,
            run_id,
            ok: 1,
            refusal: RefusalReason::None as u8,
            run_state: run_state as u8,
            trip_reason: TripReason::None as u8,
            _reserved: [0; 4],
            detail: [0; DETAIL_LEN],
        }
    }
    pub fn refused(
        request_id: u64,
        reason: RefusalReason,
        run_state: RunState,
        detail: &str,
    ) -> Self {
        let mut r = Self::accepted(request_id, run_state, 0);
        r.ok = 0;
        r.refusal = reason as u8;
        write_text(&mut r.detail, detail);
        r
    }
    pub fn detail(&self) -> &str {
        read_text(&self.detail)
    }
    pub fn refusal(&self) -> Result<RefusalReason, u8> {
        RefusalReason::try_from(self.refusal)
    }
    pub fn run_state(&self) -> Result<RunState, u8> {
        RunState::try_from(self.run_state)
    }
}

// ------------------------------------------------------------------------------------------------
// Event
// ------------------------------------------------------------------------------------------------

/// Something that happened, on `<prefix>/events`.
///
/// `reason` depends on `kind`: a [`TripReason`] for GuardTrip, RunEnded (None = ended normally)
/// and TripCleared; a [`RefusalReason`] for SetpointRefused; a [`ControlKind`] for ClientCommand;
/// 0 otherwise. `value` is the
/// offending value for a trip (e.g. |q - centre| in deg), the burst length for OverrunBurst, NaN
/// when there is none.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("npid::Event.v2")]
pub struct Event {
    /// +1 per event published by this daemon.
    pub seq: u64,
    pub t_mono_ns: u64,
    pub run_id: u64,
    pub value: f64,
    /// [`EventKind`] as u8.
    pub kind: u8,
    /// Joint index, or [`ALL_JOINTS`] for daemon-wide events.
    pub joint: u8,
    pub reason: u8,
    pub _reserved: [u8; 5],
    pub detail: [u8; DETAIL_LEN],
}

const _: () = assert!(core::mem::size_of::<Event>() == 40 + DETAIL_LEN);
const _: () = assert!(core::mem::align_of::<Event>() == 8);

impl Event {
    pub fn new(kind: EventKind, joint: u8, run_id: u64) -> Self {
        Event {
            seq: 0,
            t_mono_ns: 0,
            run_id,
            value: f64::NAN,
            kind: kind as u8,
            joint,
            reason: 0,
            _reserved: [0; 5],
            detail: [0; DETAIL_LEN],
        }
    }
    pub fn kind(&self) -> Result<EventKind, u8> {
        EventKind::try_from(self.kind)
    }
    pub fn detail(&self) -> &str {
        read_text(&self.detail)
    }
    /// Whether this event also goes to `<prefix>/lifecycle` (runs, trips, clears, daemon and
    /// bus up/down): the history `npidctl runs` reads.
    pub fn is_lifecycle(&self) -> bool {
        matches!(
            self.kind(),
            Ok(EventKind::RunStarted
                | EventKind::RunEnded
                | EventKind::GuardTrip
                | EventKind::TripCleared
                | EventKind::DaemonStarted
                | EventKind::DaemonStopping
                | EventKind::BusLost
                | EventKind::BusRecovered)
        )
    }
    /// The name of `reason` interpreted according to `kind`, if it is a known value.
    pub fn reason_name(&self) -> Option<&'static str> {
        match self.kind().ok()? {
            EventKind::GuardTrip | EventKind::RunEnded | EventKind::TripCleared => {
                TripReason::try_from(self.reason).ok().map(TripReason::name)
            }
            EventKind::SetpointRefused => {
                RefusalReason::try_from(self.reason).ok().map(RefusalReason::name)
            }
            EventKind::ClientCommand => {
                ControlKind::try_from(self.reason).ok().map(ControlKind::name)
            }
            _ => None,
        }
    }
}

// ------------------------------------------------------------------------------------------------
// Timing
// ------------------------------------------------------------------------------------------------

/// Loop timing statistics over the last window, on `<prefix>/timing` (about 1 Hz).
/// Percentiles from the daemon's histograms, ns.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
#[type_name("npid::Timing.v1")]
pub struct Timing {
    pub seq: u64,
    pub t_mono_ns: u64,
    /// Length of the window these statistics cover, s.
    pub window_s: f64,
    pub lateness_p50_ns: i64,
    pub lateness_p99_ns: i64,
    pub lateness_p999_ns: i64,
    pub lateness_max_ns: i64,
    pub cycle_p50_ns: u64,
    pub cycle_p99_ns: u64,
    pub cycle_max_ns: u64,
    pub bus_p50_ns: u64,
    pub bus_p99_ns: u64,
    pub bus_max_ns: u64,
    /// Cumulative overrun (skipped period) count since start.
    pub overruns: u64,
    /// Cumulative cycle count since start.
    pub cycles: u64,
}

const _: () = assert!(core::mem::size_of::<Timing>() == 15 * 8);

impl Default for Timing {
    fn default() -> Self {
        Timing {
            seq: 0,
            t_mono_ns: 0,
            window_s: 0.0,
            lateness_p50_ns: 0,
            lateness_p99_ns: 0,
            lateness_p999_ns: 0,
            lateness_max_ns: 0,
            cycle_p50_ns: 0,
            cycle_p99_ns: 0,
            cycle_max_ns: 0,
            bus_p50_ns: 0,
            bus_p99_ns: 0,
            bus_max_ns: 0,
            overruns: 0,
            cycles: 0,
        }
    }
}
