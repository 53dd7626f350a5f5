//! Our master against the virtual device in-process (in-memory transport, virtual time): the
//! current-mode startup sequence and the device's semantics.

use std::time::Duration;

use dynamixel::control_table::{addr, hardware_error, PRESENT_BLOCK};
use dynamixel::instruction::{BulkReadEntry, BulkWriteEntry};
use dynamixel::units::PresentBlock;
use dynamixel::{Error, ErrorNumber, Master, Model};
use plant::virtual_time::{VirtualBus, VirtualPort};
use plant::{Bus, Device, Joint, JointParams};

type Sim = VirtualBus<Joint>;

fn sim(ids: &[u8]) -> (Sim, Master<VirtualPort<Joint>>) {
    let params = JointParams {
        position_noise_ticks: 0.0,
        velocity_noise_lsb: 0.0,
        ..JointParams::default()
    };
    let devices = ids
        .iter()
        .map(|&id| {
            Device::new(
                id,
                Model::Xm430W350,
                Joint::new(params.clone(), id as u64, 140f64.to_radians()),
            )
        })
        .collect();
    let vb = VirtualBus::new(Bus::new(devices, 7));
    let mut m = Master::new(vb.port(), 1_000_000);
    m.set_margin(Duration::from_millis(20));
    (vb, m)
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread().enable_time().start_paused(true).build().unwrap()
}

/// The startup sequence of ARCHITECTURE section 5, as npidd will run it.
async fn startup(m: &mut Master<VirtualPort<Joint>>, id: u8) {
    let ping = m.ping(id).await.unwrap();
    assert_eq!(Model::from_model_number(ping.data.model_number), Some(Model::Xm430W350));
    m.write_u8(id, addr::TORQUE_ENABLE, 0).await.unwrap();
    m.write_u8(id, addr::RETURN_DELAY_TIME, 0).await.unwrap();
    m.set_return_delay(0);
    m.write_u8(id, addr::OPERATING_MODE, 0).await.unwrap();
    // The mode write reset Goal Current to Current Limit: the reason for the next write.
    assert_eq!(m.read_i16(id, addr::GOAL_CURRENT).await.unwrap().data, 1193);
    m.write_i16(id, addr::GOAL_CURRENT, 0).await.unwrap();
    m.write_u8(id, addr::BUS_WATCHDOG, 5).await.unwrap();
    m.write_u8(id, addr::TORQUE_ENABLE, 1).await.unwrap();
}

async fn present(m: &mut Master<VirtualPort<Joint>>, id: u8) -> PresentBlock {
    let mut b = [0u8; 10];
    m.read(id, PRESENT_BLOCK.0, &mut b).await.unwrap();
    PresentBlock::decode(&b)
}

#[test]
fn startup_sequence_and_goal_current_moves_the_joint_with_the_documented_sign() {
    let (vb, mut m) = sim(&[6]);
    rt().block_on(async {
        startup(&mut m, 6).await;
        let q0 = present(&mut m, 6).await.position;
        // +30 raw (80 mA) of Goal Current turns the joint the positive way.
        for _ in 0..24 {
            m.write_i16(6, addr::GOAL_CURRENT, 30).await.unwrap();
            vb.advance(1.0 / 24.0);
        }
        let p = present(&mut m, 6).await;
        assert!(p.position > q0 + 100, "moved {} ticks", p.position - q0);
        assert!(p.velocity > 0);
        assert!(p.current > 0);
        for _ in 0..24 {
            m.write_i16(6, addr::GOAL_CURRENT, -30).await.unwrap();
            vb.advance(1.0 / 24.0);
        }
        assert!(present(&mut m, 6).await.velocity < 0);
    });
}

#[test]
fn eeprom_is_locked_while_torque_is_on() {
    let (_vb, mut m) = sim(&[6]);
    rt().block_on(async {
        startup(&mut m, 6).await;
        let e = m.write_u8(6, addr::OPERATING_MODE, 3).await.unwrap_err();
        assert_eq!(e.device_error(), Some(ErrorNumber::AccessError));
        let e = m.write_u8(6, addr::RETURN_DELAY_TIME, 10).await.unwrap_err();
        assert_eq!(e.device_error(), Some(ErrorNumber::AccessError));
        m.write_u8(6, addr::TORQUE_ENABLE, 0).await.unwrap();
        m.write_u8(6, addr::OPERATING_MODE, 3).await.unwrap();
    });
}

#[test]
fn write_checks_ranges_limits_lengths_and_addresses() {
    let (_vb, mut m) = sim(&[6]);
    rt().block_on(async {
        startup(&mut m, 6).await;
        let err = |r: Result<_, Error>| r.unwrap_err().device_error();
        // Goal Current is limited by Current Limit.
        assert_eq!(
            err(m.write_i16(6, addr::GOAL_CURRENT, 1194).await),
            Some(ErrorNumber::DataLimitError)
        );
        assert_eq!(
            err(m.write_i16(6, addr::GOAL_CURRENT, -1194).await),
            Some(ErrorNumber::DataLimitError)
        );
        m.write_i16(6, addr::GOAL_CURRENT, -1193).await.unwrap();
        // Lower the limit: the goal is checked against the new one.
        m.write_u8(6, addr::TORQUE_ENABLE, 0).await.unwrap();
        m.write_u16(6, addr::CURRENT_LIMIT, 100).await.unwrap();
        assert_eq!(
            err(m.write_i16(6, addr::GOAL_CURRENT, 101).await),
            Some(ErrorNumber::DataLimitError)
        );
        assert_eq!(
            err(m.write_u16(6, addr::CURRENT_LIMIT, 1194).await),
            Some(ErrorNumber::DataRangeError)
        );
        // Operating mode: only defined values.
        assert_eq!(
            err(m.write_u8(6, addr::OPERATING_MODE, 2).await),
            Some(ErrorNumber::DataRangeError)
        );
        // A short write of a 2-byte item, a write into the middle of an item.
        assert_eq!(
            err(m.write(6, addr::GOAL_CURRENT, &[1]).await),
            Some(ErrorNumber::DataLengthError)
        );
        assert_eq!(
            err(m.write(6, addr::GOAL_CURRENT + 1, &[0]).await),
            Some(ErrorNumber::AccessError)
        );
        // Read-only items and undefined addresses.
        assert_eq!(
            err(m.write_u16(6, addr::MODEL_NUMBER, 1).await),
            Some(ErrorNumber::AccessError)
        );
        assert_eq!(
            err(m.write_i16(6, addr::PRESENT_CURRENT, 1).await),
            Some(ErrorNumber::AccessError)
        );
        assert_eq!(err(m.write_u8(6, 14, 0).await), Some(ErrorNumber::AccessError));
        let mut b = [0u8; 2];
        assert_eq!(err(m.read(6, 14, &mut b).await), Some(ErrorNumber::AccessError));
        let mut b = [0u8; 8];
        assert_eq!(err(m.read(6, 660, &mut b).await), Some(ErrorNumber::DataLengthError));
        // A multi-item write is all or nothing.
        m.write_u8(6, addr::TORQUE_ENABLE, 1).await.unwrap();
        let r = m.write(6, addr::TORQUE_ENABLE, &[0, 5]).await; // Torque Enable 0, LED 5 (out of range)
        assert_eq!(err(r), Some(ErrorNumber::DataRangeError));
        // Across the reserved bytes 66..67: refused.
        let r = m.write(6, addr::TORQUE_ENABLE, &[0, 0, 0, 0, 2]).await;
        assert_eq!(err(r), Some(ErrorNumber::AccessError));
        assert_eq!(m.read_u8(6, addr::TORQUE_ENABLE).await.unwrap().data, 1);
        // And a good one lands whole (Torque Enable, LED).
        m.write(6, addr::TORQUE_ENABLE, &[0, 1]).await.unwrap();
        assert_eq!(m.read_u16(6, addr::TORQUE_ENABLE).await.unwrap().data, 0x0100);
    });
}

#[test]
fn status_return_level_and_return_delay() {
    let (_vb, mut m) = sim(&[6]);
    rt().block_on(async {
        m.write_u8(6, addr::STATUS_RETURN_LEVEL, 1).await.unwrap();
        // Now writes are not answered: a master that expects a reply times out...
        assert!(matches!(m.write_u8(6, addr::LED, 1).await, Err(Error::Timeout { .. })));
        // ...and one that knows the level does not wait; reads are still answered.
        m.set_status_return_level(1);
        m.write_u8(6, addr::LED, 0).await.unwrap();
        assert_eq!(m.read_u8(6, addr::STATUS_RETURN_LEVEL).await.unwrap().data, 1);
        m.write_u8(6, addr::STATUS_RETURN_LEVEL, 0).await.unwrap();
        let mut b = [0u8; 1];
        assert!(matches!(m.read(6, addr::LED, &mut b).await, Err(Error::Timeout { .. })));
        // Ping is always answered.
        m.ping(6).await.unwrap();
        m.write_u8(6, addr::STATUS_RETURN_LEVEL, 2).await.unwrap();
        m.set_status_return_level(2);
        m.write_u8(6, addr::LED, 1).await.unwrap();
    });
}

#[test]
fn bus_watchdog_expiry_stops_the_motor_and_locks_goals_until_cleared() {
    let (vb, mut m) = sim(&[6]);
    rt().block_on(async {
        startup(&mut m, 6).await; // watchdog 5 = 100 ms
        m.write_i16(6, addr::GOAL_CURRENT, 40).await.unwrap();
        vb.advance(0.05);
        assert!(vb.with(|b| b.device(6).unwrap().output_enabled()));
        // The master goes quiet for 150 ms.
        vb.advance(0.15);
        assert!(
            vb.with(|b| !b.device(6).unwrap().output_enabled()),
            "motor still driven after expiry"
        );
        assert_eq!(m.read_u8(6, addr::BUS_WATCHDOG).await.unwrap().data as i8, -1);
        let e = m.write_i16(6, addr::GOAL_CURRENT, 0).await.unwrap_err();
        assert_eq!(e.device_error(), Some(ErrorNumber::DataRangeError));
        // The joint coasts to rest.
        vb.advance(2.0);
        assert_eq!(present(&mut m, 6).await.velocity, 0);
        // Recovery: watchdog 0, goals again, re-arm.
        m.write_u8(6, addr::BUS_WATCHDOG, 0).await.unwrap();
        m.write_i16(6, addr::GOAL_CURRENT, 0).await.unwrap();
        m.write_u8(6, addr::BUS_WATCHDOG, 5).await.unwrap();
        assert!(vb.with(|b| b.device(6).unwrap().output_enabled()));
    });
}

#[test]
fn hardware_error_latches_alert_until_reboot() {
    let (vb, mut m) = sim(&[6]);
    rt().block_on(async {
        startup(&mut m, 6).await;
        vb.with(|b| plant::pty::apply_fault(b, 6, "hwerror", Some("overload"))).unwrap();
        // The Alert flag is on every reply; Overload is in the default Shutdown set, so the
        // torque is off and cannot come back on.
        let r = m.read_u8(6, addr::HARDWARE_ERROR_STATUS).await.unwrap();
        assert!(r.alert);
        assert_eq!(r.data, hardware_error::OVERLOAD);
        assert_eq!(m.read_u8(6, addr::TORQUE_ENABLE).await.unwrap().data, 0);
        assert!(m.ping(6).await.unwrap().alert);
        let e = m.write_u8(6, addr::TORQUE_ENABLE, 1).await.unwrap_err();
        assert!(
            matches!(e, Error::Device { number: ErrorNumber::ResultFail, alert: true, .. }),
            "{e}"
        );
        m.reboot(6).await.unwrap();
        let r = m.read_u8(6, addr::HARDWARE_ERROR_STATUS).await.unwrap();
        assert!(!r.alert);
        assert_eq!(r.data, 0);
        startup(&mut m, 6).await;
    });
}

#[test]
fn silent_device_times_out_and_recovers() {
    let (vb, mut m) = sim(&[6]);
    rt().block_on(async {
        m.ping(6).await.unwrap();
        vb.with(|b| plant::pty::apply_fault(b, 6, "silent", Some("on"))).unwrap();
        for _ in 0..3 {
            assert!(matches!(m.ping(6).await, Err(Error::Timeout { id: 6, .. })));
        }
        vb.with(|b| plant::pty::apply_fault(b, 6, "silent", Some("off"))).unwrap();
        m.ping(6).await.unwrap();
        assert_eq!(m.stats().timeouts, 3);
    });
}

#[test]
fn corrupted_and_dropped_replies_are_typed_errors_and_the_master_stays_usable() {
    let (vb, mut m) = sim(&[6]);
    rt().block_on(async {
        vb.with(|b| plant::pty::apply_fault(b, 6, "corrupt", Some("0.05"))).unwrap();
        let (mut ok, mut bad) = (0, 0);
        for _ in 0..300 {
            match m.read_u16(6, addr::MODEL_NUMBER).await {
                Ok(r) => {
                    assert_eq!(r.data, 1020, "a corrupted reply was accepted");
                    ok += 1;
                }
                Err(e) => {
                    assert!(
                        matches!(
                            e.kind(),
                            dynamixel::ErrorKind::Corrupt
                                | dynamixel::ErrorKind::Timeout
                                | dynamixel::ErrorKind::Unexpected
                        ),
                        "{e}"
                    );
                    bad += 1;
                }
            }
        }
        assert!(ok > 50 && bad > 50, "ok {ok} bad {bad}");
        vb.with(|b| plant::pty::apply_fault(b, 6, "corrupt", Some("0"))).unwrap();
        vb.with(|b| plant::pty::apply_fault(b, 6, "drop", Some("0.5"))).unwrap();
        let mut t = 0;
        for _ in 0..100 {
            if let Err(e) = m.ping(6).await {
                assert!(matches!(e, Error::Timeout { .. }));
                t += 1;
            }
        }
        assert!((25..=75).contains(&t), "{t} of 100 dropped at rate 0.5");
        vb.with(|b| b.slot_mut(6).unwrap().faults = Default::default());
        m.ping(6).await.unwrap();
    });
}

#[test]
fn group_instructions_over_two_devices() {
    let (_vb, mut m) = sim(&[1, 2]);
    rt().block_on(async {
        // Sync Write then Sync Read, Fast Sync Read, Bulk Read, Fast Bulk Read, Bulk Write.
        let ids = [1u8, 2];
        m.sync_write(addr::LED, 1, &ids, &[1, 0]).await.unwrap();
        let mut d = [0u8; 2];
        m.sync_read(addr::LED, 1, &ids, &mut d).await.unwrap();
        assert_eq!(d, [1, 0]);
        let mut d = [0u8; 20];
        m.fast_sync_read(PRESENT_BLOCK.0, 10, &ids, &mut d).await.unwrap();
        let p1 = PresentBlock::decode(d[..10].try_into().unwrap());
        assert_eq!(p1.position, 1593);
        m.bulk_write(&[
            BulkWriteEntry { id: 1, address: addr::RETURN_DELAY_TIME, data: &[3] },
            BulkWriteEntry { id: 2, address: addr::GOAL_CURRENT, data: &[7, 0] },
        ])
        .await
        .unwrap();
        let entries = [
            BulkReadEntry { id: 1, address: addr::RETURN_DELAY_TIME, length: 1 },
            BulkReadEntry { id: 2, address: addr::GOAL_CURRENT, length: 2 },
        ];
        let mut d = [0u8; 3];
        m.bulk_read(&entries, &mut d).await.unwrap();
        assert_eq!(d, [3, 7, 0]);
        let mut d2 = [0u8; 3];
        m.fast_bulk_read(&entries, &mut d2).await.unwrap();
        assert_eq!(d2, d);
        // Broadcast ping finds both, in ID order.
        let found = m.broadcast_ping(Duration::from_millis(30)).await.unwrap();
        assert_eq!(found.iter().map(|r| r.id).collect::<Vec<_>>(), [1, 2]);
        // A missing device spoils the fast read; the plain one fails with a timeout for it.
        let mut d = [0u8; 30];
        assert!(m.fast_sync_read(PRESENT_BLOCK.0, 10, &[1, 2, 3], &mut d).await.is_err());
        assert!(matches!(
            m.sync_read(PRESENT_BLOCK.0, 10, &[1, 2, 3], &mut d).await,
            Err(Error::Timeout { id: 3, .. })
        ));
        let mut d = [0u8; 20];
        m.fast_sync_read(PRESENT_BLOCK.0, 10, &ids, &mut d).await.unwrap();
    });
}

#[test]
fn reg_write_action_factory_reset_clear_backup() {
    let (vb, mut m) = sim(&[6]);
    rt().block_on(async {
        assert_eq!(
            m.action(6).await.unwrap_err().device_error(),
            Some(ErrorNumber::InstructionError)
        );
        m.reg_write(6, addr::LED, &[1]).await.unwrap();
        assert_eq!(m.read_u8(6, addr::REGISTERED_INSTRUCTION).await.unwrap().data, 1);
        assert_eq!(m.read_u8(6, addr::LED).await.unwrap().data, 0);
        m.action(6).await.unwrap();
        assert_eq!(m.read_u8(6, addr::LED).await.unwrap().data, 1);
        assert_eq!(m.read_u8(6, addr::REGISTERED_INSTRUCTION).await.unwrap().data, 0);

        m.write_u8(6, addr::RETURN_DELAY_TIME, 7).await.unwrap();
        m.control_table_backup(6, dynamixel::instruction::Backup::Store).await.unwrap();
        m.write_u8(6, addr::RETURN_DELAY_TIME, 9).await.unwrap();
        m.control_table_backup(6, dynamixel::instruction::Backup::Restore).await.unwrap();
        assert_eq!(m.read_u8(6, addr::RETURN_DELAY_TIME).await.unwrap().data, 7);
        m.factory_reset(6, dynamixel::instruction::FactoryReset::ExceptId).await.unwrap();
        assert_eq!(m.read_u8(6, addr::RETURN_DELAY_TIME).await.unwrap().data, 250);
        m.set_return_delay(250);

        // Clear the multi-turn count while stopped: Present Position back to one turn.
        vb.with(|b| {
            b.device_mut(6).unwrap().actuator_mut().set_position(3.0 * std::f64::consts::TAU + 1.0)
        });
        vb.advance(0.01);
        assert!(m.read_i32(6, addr::PRESENT_POSITION).await.unwrap().data > 4096);
        m.clear(6, dynamixel::instruction::Clear::MultiTurn).await.unwrap();
        let p = m.read_i32(6, addr::PRESENT_POSITION).await.unwrap().data;
        assert!((0..4096).contains(&p), "{p}");
        // Undefined instruction: Instruction Error.
        let e = m.write_u8(6, addr::TORQUE_ENABLE, 2).await.unwrap_err();
        assert_eq!(e.device_error(), Some(ErrorNumber::DataRangeError));
    });
}

#[test]
fn position_mode_precentres_the_joint() {
    let (vb, mut m) = sim(&[6]);
    rt().block_on(async {
        m.write_u8(6, addr::OPERATING_MODE, 3).await.unwrap();
        m.write_u8(6, addr::TORQUE_ENABLE, 1).await.unwrap();
        let target = 1593 + 200; // about 157.6 deg
        m.write_i32(6, addr::GOAL_POSITION, target).await.unwrap();
        for _ in 0..30 {
            vb.advance(0.1);
            m.ping(6).await.unwrap(); // keep talking
        }
        let p = m.read_i32(6, addr::PRESENT_POSITION).await.unwrap().data;
        assert!((p - target).abs() <= 12, "position {p}, target {target}");
    });
}
