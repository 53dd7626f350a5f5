//! The RT thread: `mlockall`, SCHED_FIFO at a configured priority, optional CPU affinity, a
//! pre-faulted stack (ARCHITECTURE.md §4).
//!
//! Nothing here fails silently and nothing refused is fatal: each refusal (not root, no
//! `RLIMIT_RTPRIO`, a priority outside 1..=99, a CPU not in the allowed set, `RLIMIT_MEMLOCK`)
//! becomes a typed [`RtWarning`] and the thread carries on with what it has (SCHED_OTHER, the
//! inherited affinity, unlocked memory). [`Applied`] reports what was actually in force, read back
//! from the kernel after applying, so the daemon can log the warnings loudly and publish the rest.

use nix::errno::Errno;
use nix::sched::{sched_getaffinity, sched_setaffinity, CpuSet};
use nix::sys::mman::{mlockall, MlockAllFlags};
use nix::unistd::Pid;
use std::sync::OnceLock;
use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
};

/// What the RT thread asks for.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RtConfig {
    /// Thread name (at most 15 bytes are visible to the kernel).
    pub name: String,
    /// SCHED_FIFO priority, 1..=99. Anything else is refused with
    /// [`RtWarning::InvalidPriority`] and the thread runs SCHED_OTHER.
    pub priority: u8,
    /// CPUs to pin the thread to; empty keeps the inherited affinity.
    pub cpus: Vec<usize>,
    /// Call `mlockall(MCL_CURRENT | MCL_FUTURE)` (once per process) before the loop.
    pub lock_memory: bool,
    /// The thread's stack size in bytes.
    pub stack_size: usize,
    /// Bytes of stack to touch before the loop so the loop takes no stack page faults
    /// (clamped to `stack_size` less a 64 KiB margin).
    pub prefault_stack: usize,
    /// Hold this PM QoS CPU latency target (µs) on `/dev/cpu_dma_latency` for the rest of the
    /// process (once per process; the first value wins), as cyclictest does by default. 0 keeps
    /// the CPUs out of deep idle states (on this VM's `haltpoll` cpuidle it halves the 1 kHz
    /// median wake lateness); it costs power. `None` leaves power management alone.
    pub cpu_dma_latency_us: Option<u32>,
}

impl Default for RtConfig {
    fn default() -> Self {
        RtConfig {
            name: "npidd-rt".into(),
            priority: 80,
            cpus: Vec::new(),
            lock_memory: true,
            stack_size: 2 << 20,
            prefault_stack: 512 << 10,
            cpu_dma_latency_us: Some(0),
        }
    }
}

/// A scheduling policy as read back from the kernel.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum Policy {
    Fifo,
    RoundRobin,
    Other,
    Batch,
    Idle,
    Deadline,
    /// Could not be read back.
    Unknown,
}

impl std::fmt::Display for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Policy::Fifo => "SCHED_FIFO",
            Policy::RoundRobin => "SCHED_RR",
            Policy::Other => "SCHED_OTHER",
            Policy::Batch => "SCHED_BATCH",
            Policy::Idle => "SCHED_IDLE",
            Policy::Deadline => "SCHED_DEADLINE",
            Policy::Unknown => "unknown",
        })
    }
}

/// Something asked for and not obtained. The thread still runs; the caller must log it loudly
/// and publish it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RtWarning {
    /// The priority is outside what SCHED_FIFO allows (1..=99): the thread runs SCHED_OTHER.
    InvalidPriority { requested: u8, min: i32, max: i32 },
    /// The kernel refused SCHED_FIFO (EPERM: not root / no CAP_SYS_NICE and `RLIMIT_RTPRIO`
    /// below the priority): the thread runs SCHED_OTHER.
    FifoRefused { requested: u8, errno: Errno, rlimit_rtprio: Option<u64> },
    /// SCHED_FIFO was set but reading it back disagrees.
    FifoNotInForce { requested: u8, policy: Policy, priority: i32 },
    /// `mlockall` was refused (EPERM/ENOMEM: `RLIMIT_MEMLOCK`, no CAP_IPC_LOCK): page faults
    /// may stall the loop.
    MemoryLockRefused { errno: Errno, rlimit_memlock: Option<u64> },
    /// The CPU set could not be applied (CPU does not exist or is outside the cpuset); the
    /// inherited affinity is kept.
    AffinityRefused { requested: Vec<usize>, errno: Errno },
    /// `/dev/cpu_dma_latency` could not be opened or written: deep CPU idle states stay
    /// allowed and wake lateness is higher.
    CpuDmaLatencyRefused { requested_us: u32, errno: Errno },
}

fn fmt_limit(l: Option<u64>) -> String {
    match l {
        None => "unknown".into(),
        Some(u64::MAX) => "unlimited".into(),
        Some(v) => v.to_string(),
    }
}

impl std::fmt::Display for RtWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RtWarning::InvalidPriority { requested, min, max } => write!(
                f,
                "RT priority {requested} is outside SCHED_FIFO's {min}..={max}: running SCHED_OTHER \
                 (not real-time)"
            ),
            RtWarning::FifoRefused { requested, errno, rlimit_rtprio } => write!(
                f,
                "SCHED_FIFO priority {requested} refused ({errno}: {}; RLIMIT_RTPRIO={}): running \
                 SCHED_OTHER (not real-time); run as root, grant CAP_SYS_NICE or raise \
                 RLIMIT_RTPRIO (systemd LimitRTPRIO=)",
                errno.desc(),
                fmt_limit(*rlimit_rtprio)
            ),
            RtWarning::FifoNotInForce { requested, policy, priority } => write!(
                f,
                "SCHED_FIFO priority {requested} requested but {policy} priority {priority} is in force"
            ),
            RtWarning::MemoryLockRefused { errno, rlimit_memlock } => write!(
                f,
                "mlockall(MCL_CURRENT|MCL_FUTURE) refused ({errno}: {}; RLIMIT_MEMLOCK={}): memory \
                 is not locked, page faults may stall the loop (systemd LimitMEMLOCK=infinity)",
                errno.desc(),
                fmt_limit(*rlimit_memlock)
            ),
            RtWarning::AffinityRefused { requested, errno } => write!(
                f,
                "CPU affinity {requested:?} refused ({errno}: {}): keeping the inherited affinity",
                errno.desc()
            ),
            RtWarning::CpuDmaLatencyRefused { requested_us, errno } => write!(
                f,
                "PM QoS /dev/cpu_dma_latency={requested_us}us refused ({errno}: {}): deep CPU idle \
                 states stay allowed, wake lateness will be higher",
                errno.desc()
            ),
        }
    }
}

impl std::error::Error for RtWarning {}

/// What is actually in force on the RT thread, read back after applying [`RtConfig`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Applied {
    /// The scheduling policy in force.
    pub policy: Policy,
    /// Its static priority (0 for the normal policies).
    pub priority: i32,
    /// The CPUs the thread may run on.
    pub cpus: Vec<usize>,
    /// Whether the process's memory is locked (`mlockall` succeeded in this process).
    pub memory_locked: bool,
    /// Bytes of stack touched before the loop.
    pub stack_prefaulted: usize,
    /// The PM QoS CPU latency target this process holds (µs), if any.
    pub cpu_dma_latency_us: Option<u32>,
    /// What was refused; empty when everything asked for is in force.
    pub warnings: Vec<RtWarning>,
}

impl Applied {
    /// SCHED_FIFO (or another real-time policy) with a non-zero priority is in force.
    pub fn is_realtime(&self) -> bool {
        matches!(self.policy, Policy::Fifo | Policy::RoundRobin) && self.priority > 0
    }
}

impl std::fmt::Display for Applied {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "policy={} priority={} cpus={:?} memory_locked={} stack_prefaulted={} \
             cpu_dma_latency_us={:?} warnings={}",
            self.policy,
            self.priority,
            self.cpus,
            self.memory_locked,
            self.stack_prefaulted,
            self.cpu_dma_latency_us,
            self.warnings.len()
        )
    }
}

static MEMLOCK: OnceLock<Result<(), Errno>> = OnceLock::new();

fn rlimit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: valid out-pointer.
    if unsafe { libc::getrlimit(resource, &mut r) } == 0 {
        Some(if r.rlim_cur == libc::RLIM_INFINITY { u64::MAX } else { r.rlim_cur })
    } else {
        None
    }
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`, done at most once per process; later calls return the
/// first call's outcome.
pub fn lock_memory() -> Result<(), RtWarning> {
    let r =
        *MEMLOCK.get_or_init(|| mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE));
    r.map_err(|errno| RtWarning::MemoryLockRefused {
        errno,
        rlimit_memlock: rlimit(libc::RLIMIT_MEMLOCK),
    })
}

static DMA_LATENCY: OnceLock<Result<(std::fs::File, u32), Errno>> = OnceLock::new();

/// Write `us` to `/dev/cpu_dma_latency` and keep the file open for the rest of the process (the
/// kernel drops the request when it is closed). Once per process: later calls return the first
/// call's outcome and value.
pub fn hold_cpu_dma_latency(us: u32) -> Result<u32, RtWarning> {
    let r = DMA_LATENCY.get_or_init(|| {
        use std::io::Write;
        let err = |e: std::io::Error| Errno::from_raw(e.raw_os_error().unwrap_or(libc::EIO));
        let mut f =
            std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency").map_err(err)?;
        f.write_all(&(us.min(i32::MAX as u32) as i32).to_ne_bytes()).map_err(err)?;
        Ok((f, us))
    });
    match r {
        Ok((_, held)) => Ok(*held),
        Err(errno) => Err(RtWarning::CpuDmaLatencyRefused { requested_us: us, errno: *errno }),
    }
}

/// The PM QoS CPU latency target held by [`hold_cpu_dma_latency`], if any.
pub fn cpu_dma_latency() -> Option<u32> {
    match DMA_LATENCY.get() {
        Some(Ok((_, us))) => Some(*us),
        _ => None,
    }
}

/// Whether [`lock_memory`] has succeeded in this process.
pub fn memory_locked() -> bool {
    matches!(MEMLOCK.get(), Some(Ok(())))
}

#[inline(never)]
fn touch_stack(chunks: usize) -> usize {
    const CHUNK: usize = 16 << 10;
    let mut buf = [0u8; CHUNK];
    // Write every page of this frame so the kernel maps it now.
    let mut i = 0;
    while i < CHUNK {
        // SAFETY: in bounds.
        unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
        i += 4096;
    }
    std::hint::black_box(&mut buf);
    if chunks > 1 {
        CHUNK + touch_stack(chunks - 1)
    } else {
        CHUNK
    }
}

/// Touch `bytes` of the calling thread's stack (below the current frame); returns bytes touched.
pub fn prefault_stack(bytes: usize) -> usize {
    let chunks = bytes.div_ceil(16 << 10);
    if chunks == 0 {
        0
    } else {
        touch_stack(chunks)
    }
}

fn policy_of(p: ThreadSchedulePolicy) -> Policy {
    use thread_priority::NormalThreadSchedulePolicy as N;
    match p {
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo) => Policy::Fifo,
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::RoundRobin) => {
            Policy::RoundRobin
        }
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Deadline) => Policy::Deadline,
        ThreadSchedulePolicy::Normal(N::Other) => Policy::Other,
        ThreadSchedulePolicy::Normal(N::Batch) => Policy::Batch,
        ThreadSchedulePolicy::Normal(N::Idle) => Policy::Idle,
    }
}

/// The calling thread's policy and priority, read back from the kernel.
pub fn current_policy() -> (Policy, i32) {
    match thread_priority::unix::thread_schedule_policy_param(thread_priority::thread_native_id()) {
        Ok((p, params)) => (policy_of(p), params.sched_priority),
        Err(_) => (Policy::Unknown, 0),
    }
}

/// The calling thread's allowed CPUs.
pub fn current_cpus() -> Vec<usize> {
    match sched_getaffinity(Pid::from_raw(0)) {
        Ok(set) => (0..CpuSet::count()).filter(|&c| set.is_set(c).unwrap_or(false)).collect(),
        Err(_) => Vec::new(),
    }
}

fn set_affinity(cpus: &[usize]) -> Result<(), Errno> {
    let mut set = CpuSet::new();
    for &c in cpus {
        set.set(c)?;
    }
    sched_setaffinity(Pid::from_raw(0), &set)
}

fn set_fifo(priority: u8) -> Result<(), RtWarning> {
    let fifo = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    // SAFETY: plain queries.
    let (min, max) = unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    };
    let invalid = RtWarning::InvalidPriority { requested: priority, min, max };
    if !(min..=max).contains(&(priority as i32)) || min < 1 {
        return Err(invalid);
    }
    let value = ThreadPriorityValue::try_from(priority).map_err(|_| invalid.clone())?;
    let r = thread_priority::unix::set_thread_priority_and_policy(
        thread_priority::thread_native_id(),
        ThreadPriority::Crossplatform(value),
        fifo,
    );
    match r {
        Ok(()) => Ok(()),
        Err(thread_priority::Error::OS(e)) => Err(RtWarning::FifoRefused {
            requested: priority,
            errno: Errno::from_raw(e),
            rlimit_rtprio: rlimit(libc::RLIMIT_RTPRIO),
        }),
        Err(_) => Err(invalid),
    }
}

/// Apply `cfg` to the calling thread (memory lock, affinity, stack pre-fault, SCHED_FIFO, in that
/// order) and report what is in force. Never fails: refusals are in [`Applied::warnings`].
pub fn apply_to_current_thread(cfg: &RtConfig) -> Applied {
    let mut warnings = Vec::new();
    if cfg.lock_memory {
        if let Err(w) = lock_memory() {
            warnings.push(w);
        }
    }
    if !cfg.cpus.is_empty() {
        if let Err(errno) = set_affinity(&cfg.cpus) {
            warnings.push(RtWarning::AffinityRefused { requested: cfg.cpus.clone(), errno });
        }
    }
    if let Some(us) = cfg.cpu_dma_latency_us {
        if let Err(w) = hold_cpu_dma_latency(us) {
            warnings.push(w);
        }
    }
    let want = cfg.prefault_stack.min(cfg.stack_size.saturating_sub(64 << 10));
    let stack_prefaulted = prefault_stack(want);
    let fifo = set_fifo(cfg.priority);
    if fifo.is_err() {
        // Fall back explicitly: a thread spawned by a real-time thread inherits its policy.
        let other = libc::sched_param { sched_priority: 0 };
        // SAFETY: valid thread handle (self) and param; lowering the policy is always allowed.
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &other) };
    }
    let (policy, priority) = current_policy();
    match fifo {
        Err(w) => warnings.push(w),
        Ok(()) if policy != Policy::Fifo || priority != cfg.priority as i32 => {
            warnings.push(RtWarning::FifoNotInForce { requested: cfg.priority, policy, priority })
        }
        Ok(()) => {}
    }
    Applied {
        policy,
        priority,
        cpus: current_cpus(),
        memory_locked: memory_locked(),
        stack_prefaulted,
        cpu_dma_latency_us: cpu_dma_latency(),
        warnings,
    }
}

/// A running RT thread and what was applied to it.
#[derive(Debug)]
pub struct RtThread<R> {
    applied: Applied,
    handle: std::thread::JoinHandle<R>,
}

impl<R> RtThread<R> {
    /// What is in force on the thread (log `warnings` loudly, publish the rest).
    pub fn applied(&self) -> &Applied {
        &self.applied
    }

    /// Wait for the thread's body to return.
    pub fn join(self) -> std::thread::Result<R> {
        self.handle.join()
    }

    /// Whether the body has returned.
    pub fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// The std handle.
    pub fn thread(&self) -> &std::thread::Thread {
        self.handle.thread()
    }
}

/// Spawn the RT thread: apply `cfg` on it, report back what is in force, then run `body` with
/// that report. Returns once the settings are applied (so `applied()` is known before the loop
/// runs). An error only when the OS cannot create the thread at all.
pub fn spawn<F, R>(cfg: RtConfig, body: F) -> std::io::Result<RtThread<R>>
where
    F: FnOnce(&Applied) -> R + Send + 'static,
    R: Send + 'static,
{
    let (tx, rx) = std::sync::mpsc::sync_channel::<Applied>(1);
    let handle = std::thread::Builder::new()
        .name(cfg.name.clone())
        .stack_size(cfg.stack_size.max(128 << 10))
        .spawn(move || {
            let applied = apply_to_current_thread(&cfg);
            let _ = tx.send(applied.clone());
            drop(tx);
            body(&applied)
        })?;
    match rx.recv() {
        Ok(applied) => Ok(RtThread { applied, handle }),
        Err(_) => {
            let what = match handle.join() {
                Err(_) => "panicked",
                Ok(_) => "exited",
            };
            Err(std::io::Error::other(format!("RT thread {what} while applying its settings")))
        }
    }
}
