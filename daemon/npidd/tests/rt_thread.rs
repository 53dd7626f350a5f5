//! RT thread settings: what was applied is reported, and every refusal is a typed warning with a
//! SCHED_OTHER (or inherited) fallback, never a silent failure.

use npidd::rt::thread::{self, Applied, Policy, RtConfig, RtWarning};

fn is_root() -> bool {
    // SAFETY: plain query.
    unsafe { libc::geteuid() == 0 }
}

fn cfg(priority: u8) -> RtConfig {
    RtConfig { name: "rt-test".into(), priority, prefault_stack: 64 << 10, ..Default::default() }
}

fn run(cfg: RtConfig) -> Applied {
    let t = thread::spawn(cfg, |applied| {
        // What the body sees is what the kernel says for this very thread.
        let (policy, prio) = thread::current_policy();
        assert_eq!((policy, prio), (applied.policy, applied.priority));
        applied.clone()
    })
    .unwrap();
    let reported = t.applied().clone();
    assert_eq!(t.join().unwrap(), reported);
    reported
}

#[test]
fn fifo_is_applied_or_the_refusal_is_reported() {
    let a = run(cfg(80));
    if a.warnings.is_empty() {
        assert_eq!((a.policy, a.priority), (Policy::Fifo, 80));
        assert!(a.is_realtime());
        assert!(a.memory_locked);
    } else {
        // Not privileged here: the refusal is typed and the thread runs SCHED_OTHER.
        assert!(!is_root(), "as root SCHED_FIFO 80 and mlockall must work: {:?}", a.warnings);
        assert!(a
            .warnings
            .iter()
            .any(|w| matches!(w, RtWarning::FifoRefused { requested: 80, .. })));
        assert_eq!(a.policy, Policy::Other);
        assert!(!a.is_realtime());
    }
    assert!(a.stack_prefaulted >= 64 << 10);
    assert!(!a.cpus.is_empty());
}

#[test]
fn impossible_priorities_fall_back_to_sched_other_with_a_typed_warning() {
    for p in [0u8, 100, 255] {
        let a = run(cfg(p));
        assert_eq!(a.policy, Policy::Other, "priority {p}");
        assert_eq!(a.priority, 0);
        assert!(!a.is_realtime());
        let w = a
            .warnings
            .iter()
            .find(|w| matches!(w, RtWarning::InvalidPriority { .. }))
            .unwrap_or_else(|| panic!("priority {p}: no InvalidPriority in {:?}", a.warnings));
        assert_eq!(*w, RtWarning::InvalidPriority { requested: p, min: 1, max: 99 });
        assert!(w.to_string().contains("SCHED_OTHER"), "{w}");
    }
}

#[test]
fn unprivileged_fifo_is_refused_with_a_typed_warning() {
    // Drop privileges on this one thread only (raw setresuid changes the calling thread's
    // credentials; glibc's wrapper would change every thread). With a non-zero effective uid the
    // thread has no CAP_SYS_NICE; with RLIMIT_RTPRIO 0 SCHED_FIFO is then refused.
    let h = std::thread::spawn(|| {
        let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        unsafe {
            assert_eq!(libc::getrlimit(libc::RLIMIT_RTPRIO, &mut lim), 0);
            if lim.rlim_cur != 0 {
                // Lower the soft limit only (root threads elsewhere are not bound by it).
                let low = libc::rlimit { rlim_cur: 0, rlim_max: lim.rlim_max };
                assert_eq!(libc::setrlimit(libc::RLIMIT_RTPRIO, &low), 0);
            }
            if libc::geteuid() == 0 {
                let r = libc::syscall(
                    libc::SYS_setresuid,
                    -1i32 as libc::uid_t,
                    65534 as libc::uid_t,
                    -1i32 as libc::uid_t,
                );
                assert_eq!(r, 0, "setresuid");
            }
        }
        // Memory locking is per process and done once; leave it to the other tests.
        let c = RtConfig { lock_memory: false, ..cfg(70) };
        thread::apply_to_current_thread(&c)
    });
    let a = h.join().unwrap();
    assert_eq!(a.policy, Policy::Other);
    assert!(!a.is_realtime());
    let w = a
        .warnings
        .iter()
        .find(|w| matches!(w, RtWarning::FifoRefused { .. }))
        .expect("FifoRefused");
    match w {
        RtWarning::FifoRefused { requested, errno, rlimit_rtprio } => {
            assert_eq!(*requested, 70);
            assert_eq!(*errno, nix::errno::Errno::EPERM);
            assert_eq!(*rlimit_rtprio, Some(0));
        }
        _ => unreachable!(),
    }
    let text = w.to_string();
    assert!(text.contains("refused") && text.contains("RLIMIT_RTPRIO"), "{text}");
}

#[test]
fn affinity_is_applied_and_reported() {
    let allowed = thread::current_cpus();
    let cpu = *allowed.last().unwrap();
    let a = run(RtConfig { cpus: vec![cpu], ..cfg(10) });
    assert!(
        !a.warnings.iter().any(|w| matches!(w, RtWarning::AffinityRefused { .. })),
        "{:?}",
        a.warnings
    );
    assert_eq!(a.cpus, vec![cpu]);
}

#[test]
fn an_impossible_cpu_is_refused_and_the_inherited_affinity_kept() {
    let allowed = thread::current_cpus();
    let a = run(RtConfig { cpus: vec![1000], ..cfg(10) });
    assert!(a.warnings.iter().any(
        |w| matches!(w, RtWarning::AffinityRefused { requested, .. } if requested == &vec![1000])
    ));
    assert_eq!(a.cpus, allowed);
}

#[test]
fn memory_lock_is_once_per_process_and_reported() {
    let first = thread::lock_memory();
    let second = thread::lock_memory();
    assert_eq!(first, second);
    assert_eq!(thread::memory_locked(), first.is_ok());
    if is_root() {
        assert!(first.is_ok(), "{first:?}");
    }
}

#[test]
fn pm_qos_latency_is_held_or_refused_with_a_typed_warning() {
    let a = run(cfg(10));
    match a.warnings.iter().find(|w| matches!(w, RtWarning::CpuDmaLatencyRefused { .. })) {
        None => assert_eq!(a.cpu_dma_latency_us, Some(0)),
        Some(w) => {
            assert!(!is_root() || !std::path::Path::new("/dev/cpu_dma_latency").exists(), "{w}");
            assert_eq!(a.cpu_dma_latency_us, None);
        }
    }
    // Once per process: the first value wins.
    assert_eq!(thread::hold_cpu_dma_latency(100).ok(), a.cpu_dma_latency_us);
}

#[test]
fn a_refused_fifo_falls_back_even_from_a_real_time_parent() {
    if !is_root() {
        return; // needs SCHED_FIFO for the parent; the unprivileged path is tested above
    }
    let parent = thread::spawn(cfg(50), |applied| {
        assert_eq!(applied.policy, Policy::Fifo);
        run(cfg(0)) // spawned from a FIFO thread: inherits FIFO 50 until the fallback
    })
    .unwrap();
    let child = parent.join().unwrap();
    assert_eq!((child.policy, child.priority), (Policy::Other, 0));
    assert!(child
        .warnings
        .iter()
        .any(|w| matches!(w, RtWarning::InvalidPriority { requested: 0, .. })));
}
