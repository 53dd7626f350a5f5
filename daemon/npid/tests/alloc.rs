//! Zero allocations per controller step, counted by a global allocator.

mod common;
use npid::config::{ControllerKind, PhiFormName};
use npid::{Joint, Measurement};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    // Per thread, so other tests and the harness running in parallel are not counted.
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
}

fn allocs() -> usize {
    ALLOCS.with(|c| c.get())
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_in_steps(joint: &mut Joint, from: usize, steps: usize) -> usize {
    let before = allocs();
    let mut acc = 0.0;
    for k in from..from + steps {
        let t = k as f64 / 24.0;
        let m = Measurement {
            t,
            q: 2.44 + 0.1 * (0.3 * t).sin(),
            qd_raw: 0.03 * (0.3 * t).cos(),
            present_current_raw: Some(1.0),
        };
        let s = joint.step(&m).unwrap();
        acc += s.current.goal_current_raw;
    }
    std::hint::black_box(acc);
    allocs() - before
}

#[test]
fn controller_steps_do_not_allocate() {
    // Allocation is allowed building the joint (the step sequence's Vec, the config), never after.
    type Edit = Box<dyn Fn(&mut npid::config::Config)>;
    let variants: [(&str, Edit); 6] = [
        ("npid deployed vector", Box::new(|_| {})),
        (
            "npid deployed vector, 32 nodes",
            Box::new(|c| c.npid.rbf_nodes = npid::rbf::MAX_RBF_NODES),
        ),
        ("npid part A", Box::new(|c| c.npid.phi_form = PhiFormName::PaperA)),
        (
            "npid, NN adapting while saturated",
            Box::new(|c| c.npid.disable_freeze_nn_on_saturation = true),
        ),
        ("pid", Box::new(|c| c.controller.kind = ControllerKind::Pid)),
        ("pid_ff", Box::new(|c| c.controller.kind = ControllerKind::PidFf)),
    ];
    for (name, edit) in variants {
        let mut cfg = common::config("headline.toml");
        edit(&mut cfg);
        cfg.guard.q_abs_guard_deg = None;
        let mut joint = Joint::new(cfg.to_params());
        allocations_in_steps(&mut joint, 0, 10);
        let n = allocations_in_steps(&mut joint, 10, 10_000);
        assert_eq!(n, 0, "{name}: {n} allocations in 10000 steps");
    }
}

#[test]
fn the_counter_counts() {
    // Guard against a vacuous pass: an allocating step would be seen.
    let before = allocs();
    let v: Vec<f64> = std::hint::black_box(vec![1.0; 16]);
    assert!(allocs() > before);
    drop(v);
}
