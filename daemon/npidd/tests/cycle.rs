//! The daemon's cycle against the virtual actuator in virtual time.

use std::path::Path;
use std::time::Duration;

use dynamixel::sequence::{self, CurrentMode};
use dynamixel::{Master, Model};
use npid::config::Config;
use npidd::cycle::{Cycle, Fault, JointSlot};
use plant::virtual_time::{VirtualBus, VirtualPort};
use plant::{Bus, Device, Joint, JointParams};

fn setup(ids: &[u8]) -> (VirtualBus<Joint>, Cycle<VirtualPort<Joint>>) {
    let devices = ids
        .iter()
        .map(|&id| {
            Device::new(
                id,
                Model::Xm430W350,
                Joint::new(JointParams::default(), id as u64, 140f64.to_radians()),
            )
        })
        .collect();
    let vb = VirtualBus::new(Bus::new(devices, 1));
    let mut m = Master::new(vb.port(), 1_000_000);
    m.set_margin(Duration::from_millis(5));
    let cfg =
        Config::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/headline.toml")))
            .unwrap();
    let joints =
        ids.iter().map(|&id| JointSlot::new(id, npid::Joint::new(cfg.to_params()))).collect();
    (vb, Cycle::new(m, joints, true, 3))
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread().enable_time().build().unwrap()
}

#[test]
fn runs_the_controller_and_writes_goals_for_two_joints() {
    let (vb, mut c) = setup(&[5, 6]);
    rt().block_on(async {
        for id in [5, 6] {
            sequence::enter_current_mode(
                &mut c.master,
                id,
                CurrentMode { return_delay: 0, bus_watchdog: 5 },
            )
            .await
            .unwrap();
        }
        for j in &mut c.joints {
            j.running = true;
        }
        let mut nonzero = 0;
        for k in 0..240 {
            let r = c.read().await;
            assert!(r.bus_ok);
            assert!(r.used_fast_read, "two joints use Fast Sync Read");
            c.step(k as f64 / 24.0);
            c.write().await.unwrap();
            assert_eq!(c.end_cycle(true), 0);
            nonzero += c.joints.iter().filter(|j| j.goal_register != 0).count();
            vb.advance(1.0 / 24.0);
        }
        assert!(nonzero > 100, "the controller never commanded current");
        // What the devices hold is what was written last.
        for j in &c.joints {
            let g = vb.with(|b| {
                b.device(j.id).unwrap().value(dynamixel::control_table::addr::GOAL_CURRENT)
            });
            assert_eq!(g, j.goal_register as i64);
            assert!(j.fault.is_none());
        }
    });
}

#[test]
fn fast_read_falls_back_and_a_silent_bus_trips_after_n_cycles() {
    let (vb, mut c) = setup(&[5, 6]);
    rt().block_on(async {
        for j in &mut c.joints {
            j.running = true;
        }
        // Device 6 stops answering Fast Sync Read... (silent = unplugged: both reads fail)
        vb.with(|b| b.slot_mut(6).unwrap().faults.silent = true);
        for k in 1..=3 {
            let r = c.read().await;
            assert!(!r.bus_ok);
            assert_eq!(c.end_cycle(false), k);
        }
        for j in &c.joints {
            assert_eq!(j.fault, Some(Fault::BusErrors { consecutive: 3 }));
        }
        vb.with(|b| b.slot_mut(6).unwrap().faults.silent = false);
        assert!(c.read().await.bus_ok);
        assert_eq!(c.end_cycle(true), 0);
        assert_eq!(c.bus_errors_total(), 3);
    });
}
