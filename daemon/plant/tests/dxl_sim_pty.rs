//! Cross-process: our master (tokio-serial) against the real `dxl-sim` binary over its PTY.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use dynamixel::control_table::{addr, hardware_error, PRESENT_BLOCK};
use dynamixel::master::serial;
use dynamixel::units::PresentBlock;
use dynamixel::{Error, ErrorNumber, Master, Model};

struct DxlSim {
    child: Child,
    link: PathBuf,
    _dir: TempDir,
}

struct TempDir(PathBuf);
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

impl DxlSim {
    fn start(name: &str, extra: &[&str]) -> DxlSim {
        let dir = std::env::temp_dir().join(format!("dxl-sim-test-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("ttyDXL");
        let mut child = Command::new(env!("CARGO_BIN_EXE_dxl-sim"))
            .arg("--link")
            .arg(&link)
            .args(["--id", "6", "--model", "XM430-W350", "--baud", "1000000"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let mut first = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut first).unwrap();
        assert!(first.starts_with(&format!("link={} pty=/dev/pts/", link.display())), "{first}");
        DxlSim { child, link, _dir: TempDir(dir) }
    }

    fn ctl(&self, cmd: &str) -> String {
        let mut s = UnixStream::connect(dynamixel_ctl(&self.link)).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        writeln!(s, "{cmd}").unwrap();
        let mut line = String::new();
        BufReader::new(s).read_line(&mut line).unwrap();
        line.trim().to_string()
    }

    fn terminate(mut self) -> std::process::ExitStatus {
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.child.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        )
        .unwrap();
        self.child.wait().unwrap()
    }
}

impl Drop for DxlSim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn dynamixel_ctl(link: &Path) -> PathBuf {
    PathBuf::from(format!("{}.ctl", link.display()))
}

fn master(link: &Path) -> Master<tokio_serial::SerialStream> {
    let port = serial::open(link.to_str().unwrap(), 1_000_000).unwrap();
    let mut m = Master::new(port, 1_000_000);
    // Generous: this is a shared VM, and timing is not what these tests check.
    m.set_margin(Duration::from_millis(100));
    m
}

/// The daemon's own sequences (dynamixel::sequence) over the PTY.
async fn startup(m: &mut Master<tokio_serial::SerialStream>, id: u8) {
    let found = dynamixel::sequence::identify(m, id, Some(Model::Xm430W350)).await.unwrap();
    assert!(!found.alert);
    dynamixel::sequence::enter_current_mode(
        m,
        id,
        dynamixel::sequence::CurrentMode { return_delay: 0, bus_watchdog: 5 },
    )
    .await
    .unwrap();
}

async fn present(m: &mut Master<tokio_serial::SerialStream>) -> PresentBlock {
    let mut b = [0u8; 10];
    m.read(6, PRESENT_BLOCK.0, &mut b).await.unwrap();
    PresentBlock::decode(&b)
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap()
}

#[test]
fn startup_move_watchdog_and_sigterm() {
    let sim = DxlSim::start("startup", &[]);
    rt().block_on(async {
        let mut m = master(&sim.link);
        startup(&mut m, 6).await;
        let q0 = present(&mut m).await.position;
        for _ in 0..20 {
            m.write_i16(6, addr::GOAL_CURRENT, 30).await.unwrap();
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let p = present(&mut m).await;
        assert!(p.position > q0 + 50 && p.velocity > 0, "{p:?} from {q0}");
        // The control socket sees the table without the bus.
        assert_eq!(sim.ctl("get 6 64 1"), "ok 01");
        // Go quiet past the 100 ms watchdog: the motor stops.
        tokio::time::sleep(Duration::from_millis(400)).await;
        let state = sim.ctl("state 6");
        assert!(state.contains("output=0") && state.contains("watchdog_expired=1"), "{state}");
        assert_eq!(m.read_u8(6, addr::BUS_WATCHDOG).await.unwrap().data, 0xFF);
        let e = m.write_i16(6, addr::GOAL_CURRENT, 0).await.unwrap_err();
        assert_eq!(e.device_error(), Some(ErrorNumber::DataRangeError));
    });
    let link = sim.link.clone();
    let status = sim.terminate();
    assert!(status.success(), "{status}");
    assert!(!link.exists() && std::fs::symlink_metadata(&link).is_err(), "link left behind");
    assert!(!dynamixel_ctl(&link).exists(), "control socket left behind");
}

#[test]
fn hardware_error_alert_until_reboot_and_silence_then_recovery() {
    let sim = DxlSim::start("faults", &[]);
    rt().block_on(async {
        let mut m = master(&sim.link);
        startup(&mut m, 6).await;
        assert_eq!(sim.ctl("fault 6 hwerror overload"), "ok");
        let r = m.read_u8(6, addr::HARDWARE_ERROR_STATUS).await.unwrap();
        assert!(r.alert && r.data == hardware_error::OVERLOAD);
        assert_eq!(sim.ctl("get 6 64 1"), "ok 00", "shutdown error must drop the torque");
        m.reboot(6).await.unwrap();
        assert!(!m.ping(6).await.unwrap().alert);

        assert_eq!(sim.ctl("fault 6 silent on"), "ok");
        m.set_margin(Duration::from_millis(20));
        for _ in 0..3 {
            assert!(matches!(m.ping(6).await, Err(Error::Timeout { id: 6, .. })));
        }
        assert_eq!(sim.ctl("fault 6 silent off"), "ok");
        m.set_margin(Duration::from_millis(100));
        m.ping(6).await.unwrap();
        // Bad control commands are refused with a reason.
        assert!(sim.ctl("fault 6 drop 2").starts_with("err rate"));
        assert!(sim.ctl("fault 9 drop 0.1").starts_with("err no device"));
        assert!(sim.ctl("frobnicate").starts_with("err unknown command"));
        assert!(sim.ctl("fault 6 hwerror nonsense").starts_with("err unknown hardware error"));
    });
}

#[test]
fn survives_the_master_closing_and_serves_the_next_one() {
    let sim = DxlSim::start("reopen", &[]);
    for round in 0..3 {
        rt().block_on(async {
            let mut m = master(&sim.link);
            let r = m.ping(6).await.unwrap_or_else(|e| panic!("round {round}: {e}"));
            assert_eq!(r.data.model_number, 1020);
            // Leave a request unanswered in flight: the next master must not be confused.
            m.get_mut().write_all(&[0xFF, 0xFF, 0xFD, 0x00, 0x06]).unwrap_or(());
        });
    }
    // A child process that opens the port and dies by SIGKILL, as npidd might.
    let mut victim = Command::new("sh")
        .arg("-c")
        .arg(format!("exec 3<>{}; sleep 30", sim.link.display()))
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(200));
    victim.kill().unwrap();
    victim.wait().unwrap();
    rt().block_on(async {
        let mut m = master(&sim.link);
        m.ping(6).await.unwrap();
    });
}

#[test]
fn bad_command_line_is_refused_with_a_reason() {
    let out = Command::new(env!("CARGO_BIN_EXE_dxl-sim"))
        .args(["--link", "/tmp/never-created-dxl", "--id", "6", "--model", "XM999"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--model XM999"));
    let out = Command::new(env!("CARGO_BIN_EXE_dxl-sim"))
        .args([
            "--link",
            "/tmp/never-created-dxl",
            "--id",
            "6",
            "--model",
            "XM430-W350",
            "--baud",
            "12345",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--baud 12345"));
}
