//! Async master over any byte transport (`AsyncRead + AsyncWrite`): tokio-serial for real ports,
//! a PTY for `dxl-sim`, an in-memory duplex in tests.
//!
//! Every transaction drains stale input, sends one instruction packet and waits for the replies
//! with a deadline computed from the wire time at the configured baud, the devices' Return Delay
//! Time and a small margin (never a fixed 34 ms). After any error the master is still usable: the
//! next transaction starts from a clean receive buffer.

mod basic;
mod group;

pub use group::Alerts;

use std::pin::Pin;
use std::task::Poll;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::time::Instant;

use crate::decoder::Decoder;
use crate::error::{Error, ErrorByte, Result};
use crate::packet::wire_len;
use crate::units::{wire_time_s, RETURN_DELAY_S_PER_LSB};

/// A reply's content: which device answered, its Alert flag, and the data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Response<T> {
    pub id: u8,
    /// A hardware error is latched on the device (read Hardware Error Status); the instruction
    /// was still executed.
    pub alert: bool,
    pub data: T,
}

/// Reply-deadline parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    pub baud: u32,
    /// The devices' Return Delay Time register value (2 us per unit).
    pub return_delay: u8,
    /// Added to every deadline: OS and adapter latency.
    pub margin: Duration,
}

impl Timing {
    /// Margin for a direct UART; USB adapters need their latency timer set to 1 ms, and more.
    pub const DEFAULT_MARGIN: Duration = Duration::from_millis(3);

    pub fn new(baud: u32) -> Self {
        // Until it is set, assume the factory Return Delay Time (250 = 500 us).
        Timing { baud, return_delay: 250, margin: Self::DEFAULT_MARGIN }
    }

    /// Deadline for `replies` status packets of `reply_params` parameter bytes each (worst-case
    /// stuffing) after a request of `request_bytes` on the wire.
    pub fn reply_deadline(
        &self,
        request_bytes: usize,
        replies: usize,
        reply_params: usize,
    ) -> Duration {
        // Error byte + params, each stuffing adding at most one byte per three.
        let body = 2 + reply_params + reply_params.div_ceil(3);
        let reply_bytes = wire_len(body) * replies;
        let wire = wire_time_s(request_bytes + reply_bytes, self.baud);
        let delay = replies as f64 * self.return_delay as f64 * RETURN_DELAY_S_PER_LSB;
        Duration::from_secs_f64(wire + delay) + self.margin
    }
}

/// Counters of what happened on the bus.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    pub transactions: u64,
    pub timeouts: u64,
    pub corrupt: u64,
    pub unexpected: u64,
    pub device_errors: u64,
    /// Stale bytes found and dropped before a request.
    pub stale_bytes: u64,
}

/// The reply copied out of the decoder, so the decoder can be used again while it is read.
#[derive(Default)]
struct Reply {
    id: u8,
    /// The status parameters with the Error byte first (for a Fast reply, ERR1 ID1 ...).
    raw: Vec<u8>,
}

impl Reply {
    fn error(&self) -> ErrorByte {
        ErrorByte(self.raw[0])
    }
    fn params(&self) -> &[u8] {
        &self.raw[1..]
    }
}

pub struct Master<T> {
    io: T,
    decoder: Decoder,
    tx: Vec<u8>,
    rx: Box<[u8]>,
    reply: Reply,
    timing: Timing,
    /// Status Return Level of the devices: 2 = every instruction answered, 1 = only Read and
    /// Ping, 0 = only Ping.
    status_return_level: u8,
    stats: Stats,
}

impl<T: AsyncRead + AsyncWrite + Unpin> Master<T> {
    pub fn new(io: T, baud: u32) -> Self {
        Master {
            io,
            decoder: Decoder::default(),
            tx: Vec::with_capacity(1024),
            rx: vec![0u8; 1024].into_boxed_slice(),
            reply: Reply { id: 0, raw: Vec::with_capacity(4096) },
            timing: Timing::new(baud),
            status_return_level: 2,
            stats: Stats::default(),
        }
    }

    pub fn timing(&self) -> Timing {
        self.timing
    }
    pub fn set_timing(&mut self, timing: Timing) {
        self.timing = timing;
    }
    /// Tell the master the Return Delay Time written to the devices, so deadlines follow it.
    pub fn set_return_delay(&mut self, return_delay: u8) {
        self.timing.return_delay = return_delay;
    }
    pub fn set_margin(&mut self, margin: Duration) {
        self.timing.margin = margin;
    }
    pub fn set_status_return_level(&mut self, level: u8) {
        self.status_return_level = level.min(2);
    }
    pub fn stats(&self) -> Stats {
        self.stats
    }
    pub fn get_mut(&mut self) -> &mut T {
        &mut self.io
    }
    pub fn into_inner(self) -> T {
        self.io
    }

    /// Drops whatever is already buffered or readable right now: late replies of an earlier
    /// transaction that timed out must not be taken for this one's.
    async fn drain_stale(&mut self) -> Result<()> {
        let mut dropped = self.decoder.pending();
        self.decoder.clear();
        loop {
            let io = &mut self.io;
            let rx = &mut self.rx;
            let n = std::future::poll_fn(|cx| {
                let mut rb = ReadBuf::new(rx);
                match Pin::new(&mut *io).poll_read(cx, &mut rb) {
                    Poll::Ready(Ok(())) => Poll::Ready(Ok(Some(rb.filled().len()))),
                    Poll::Ready(Err(e)) => Poll::Ready(Err(e)),
                    Poll::Pending => Poll::Ready(Ok(None)),
                }
            })
            .await?;
            match n {
                Some(0) => return Err(Error::Closed),
                Some(n) => dropped += n,
                None => break,
            }
        }
        self.stats.stale_bytes += dropped as u64;
        Ok(())
    }

    /// Sends the packet in `self.tx`.
    async fn send(&mut self) -> Result<usize> {
        self.stats.transactions += 1;
        self.drain_stale().await?;
        self.io.write_all(&self.tx).await?;
        self.io.flush().await?;
        Ok(self.tx.len())
    }

    /// Waits for the next status packet until `deadline` and copies it into `self.reply`.
    /// Instruction packets (an adapter's echo of our own request) are skipped.
    /// `expected_id` `None` accepts any device (broadcast ping).
    async fn recv_status(
        &mut self,
        expected_id: Option<u8>,
        deadline: Instant,
        started: Instant,
    ) -> Result<()> {
        loop {
            while let Some(frame) = self.decoder.next_frame() {
                let frame = match frame {
                    Ok(f) => f,
                    Err(e) => {
                        self.stats.corrupt += 1;
                        return Err(Error::Decode(e));
                    }
                };
                if !frame.is_status() {
                    continue;
                }
                let Some(status) = frame.status() else {
                    self.stats.corrupt += 1;
                    return Err(Error::NotStatus { id: frame.id, instruction: frame.instruction });
                };
                if let Some(expected) = expected_id.filter(|&e| e != status.id) {
                    self.stats.unexpected += 1;
                    return Err(Error::UnexpectedId { expected, received: status.id });
                }
                self.reply.id = status.id;
                self.reply.raw.clear();
                self.reply.raw.extend_from_slice(frame.params);
                return Ok(());
            }
            let read = tokio::time::timeout_at(deadline, self.io.read(&mut self.rx)).await;
            match read {
                Err(_) => {
                    self.stats.timeouts += 1;
                    let id = expected_id.unwrap_or(crate::packet::BROADCAST_ID);
                    return Err(Error::Timeout { id, waited: started.elapsed() });
                }
                Ok(Ok(0)) => return Err(Error::Closed),
                Ok(Ok(n)) => self.decoder.push(&self.rx[..n]),
                Ok(Err(e)) => return Err(Error::Io(e)),
            }
        }
    }

    /// Turns the copied reply's Error byte into a result: an error number is an error, the
    /// Alert flag alone is not.
    fn check_reply(&mut self) -> Result<bool> {
        let e = self.reply.error();
        if let Some(number) = e.number() {
            self.stats.device_errors += 1;
            return Err(Error::Device { id: self.reply.id, number, alert: e.alert() });
        }
        Ok(e.alert())
    }

    fn check_reply_len(&self, expected: usize) -> Result<()> {
        if self.reply.params().len() != expected {
            return Err(Error::ReplyLength {
                id: self.reply.id,
                expected,
                received: self.reply.params().len(),
            });
        }
        Ok(())
    }

    /// One request, one reply of `reply_params` bytes from `id`.
    async fn transact_one(&mut self, id: u8, reply_params: usize) -> Result<bool> {
        let sent = self.send().await?;
        let started = Instant::now();
        let deadline = started + self.timing.reply_deadline(sent, 1, reply_params);
        self.recv_status(Some(id), deadline, started).await?;
        // A device error comes with no data; report it before checking the length.
        let alert = self.check_reply()?;
        self.check_reply_len(reply_params)?;
        Ok(alert)
    }

    /// A request whose reply depends on the Status Return Level (everything but Ping and Read).
    async fn transact_ack(&mut self, id: u8) -> Result<Response<()>> {
        if id == crate::packet::BROADCAST_ID || self.status_return_level < 2 {
            self.send().await?;
            return Ok(Response { id, alert: false, data: () });
        }
        let alert = self.transact_one(id, 0).await?;
        Ok(Response { id, alert, data: () })
    }
}

#[cfg(feature = "serial")]
pub mod serial {
    //! Opening a real serial port with tokio-serial.
    use tokio_serial::{SerialPortBuilderExt, SerialStream};

    /// Opens `path` at `baud`, 8N1, no flow control, exclusive (TIOCEXCL).
    ///
    /// serialport sets the baud rate with the Linux termios2 ioctls (TCGETS2/TCSETS2, any rate
    /// through BOTHER). qemu-user does not emulate them (ENOSYS, "Function not implemented"),
    /// so an arm64 build run under qemu-aarch64 could not open any port. Only on ENOSYS, the
    /// port is configured with the classic termios calls and the standard rate constants
    /// (B1000000 ...) instead: every Dynamixel rate but 4.5 Mbps has one, and on a real kernel
    /// both paths give the same divisor for these rates. Real kernels have had termios2 since
    /// 2.6.20, so there this path never runs.
    pub fn open(path: &str, baud: u32) -> std::io::Result<SerialStream> {
        let builder = tokio_serial::new(path, baud)
            .data_bits(tokio_serial::DataBits::Eight)
            .parity(tokio_serial::Parity::None)
            .stop_bits(tokio_serial::StopBits::One)
            .flow_control(tokio_serial::FlowControl::None);
        #[cfg(target_os = "linux")]
        let fallback_builder = builder.clone();
        let mut port = match builder.open_native_async() {
            Ok(p) => p,
            #[cfg(target_os = "linux")]
            Err(e) if is_enosys(&e) => {
                tracing_free_warning(path);
                return termios_fallback::open(path, baud, fallback_builder);
            }
            Err(e) => return Err(e.into()),
        };
        #[cfg(unix)]
        port.set_exclusive(true)?;
        Ok(port)
    }

    #[cfg(target_os = "linux")]
    fn is_enosys(e: &tokio_serial::Error) -> bool {
        // serialport keeps only the errno's text (nix's desc() of ENOSYS), kind Unknown.
        e.kind == tokio_serial::ErrorKind::Unknown && e.description == "Function not implemented"
    }

    #[cfg(target_os = "linux")]
    fn tracing_free_warning(path: &str) {
        // This crate does not log; one line on stderr says which path configured the port.
        eprintln!(
            "dynamixel: {path}: the termios2 ioctl is not available (qemu-user?): using termios with the standard rate constants"
        );
    }

    #[cfg(target_os = "linux")]
    mod termios_fallback {
        use std::os::fd::{FromRawFd, IntoRawFd, OwnedFd};
        use tokio_serial::SerialStream;

        fn speed(baud: u32) -> Option<libc::speed_t> {
            Some(match baud {
                9_600 => libc::B9600,
                19_200 => libc::B19200,
                57_600 => libc::B57600,
                115_200 => libc::B115200,
                230_400 => libc::B230400,
                460_800 => libc::B460800,
                500_000 => libc::B500000,
                576_000 => libc::B576000,
                921_600 => libc::B921600,
                1_000_000 => libc::B1000000,
                1_152_000 => libc::B1152000,
                1_500_000 => libc::B1500000,
                2_000_000 => libc::B2000000,
                2_500_000 => libc::B2500000,
                3_000_000 => libc::B3000000,
                3_500_000 => libc::B3500000,
                4_000_000 => libc::B4000000,
                _ => return None,
            })
        }

        /// Whether `fd` is a pseudo-terminal slave (Unix98: majors 136-143).
        fn is_pty(fd: std::os::fd::RawFd) -> bool {
            // SAFETY: fstat into a zeroed struct on an open descriptor.
            let mut st: libc::stat = unsafe { std::mem::zeroed() };
            if unsafe { libc::fstat(fd, &mut st) } != 0 {
                return false;
            }
            let dev = st.st_rdev as u64;
            let major = ((dev >> 8) & 0xfff) | ((dev >> 32) & !0xfff);
            (136..=143).contains(&major)
        }

        fn last() -> std::io::Error {
            std::io::Error::last_os_error()
        }

        /// serialport's own port type from a descriptor (it takes the flock and TIOCEXCL). The
        /// type is the one `open_native` returns; `_witness` only names it and is never called
        /// (this crate does not depend on serialport directly).
        fn native<T: FromRawFd>(
            _witness: impl FnOnce() -> tokio_serial::Result<T>,
            fd: OwnedFd,
        ) -> T {
            // SAFETY: `fd` is an open descriptor we own; ownership passes to the port.
            unsafe { T::from_raw_fd(fd.into_raw_fd()) }
        }

        pub fn open(
            path: &str,
            baud: u32,
            builder: tokio_serial::SerialPortBuilder,
        ) -> std::io::Result<SerialStream> {
            let Some(rate) = speed(baud) else {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::Unsupported,
                    format!("{baud} baud needs termios2 (BOTHER), which this system lacks"),
                ));
            };
            let cpath = std::ffi::CString::new(path)
                .map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidInput))?;
            // SAFETY: a NUL-terminated path; the result is checked.
            let raw = unsafe {
                libc::open(
                    cpath.as_ptr(),
                    libc::O_RDWR | libc::O_NOCTTY | libc::O_NONBLOCK | libc::O_CLOEXEC,
                )
            };
            if raw < 0 {
                return Err(last());
            }
            // SAFETY: `raw` was just opened and is owned here.
            let fd = unsafe { OwnedFd::from_raw_fd(raw) };
            use std::os::fd::AsRawFd;
            let f = fd.as_raw_fd();
            // SAFETY: termios calls on an open descriptor with a zeroed (valid) struct.
            unsafe {
                let mut t: libc::termios = std::mem::zeroed();
                if libc::tcgetattr(f, &mut t) != 0 {
                    return Err(last());
                }
                libc::cfmakeraw(&mut t);
                t.c_cflag |= libc::CREAD | libc::CLOCAL;
                t.c_cflag &= !(libc::CSTOPB | libc::PARENB | libc::CRTSCTS | libc::CSIZE);
                t.c_cflag |= libc::CS8;
                t.c_iflag &= !(libc::IXON | libc::IXOFF | libc::IXANY);
                if libc::cfsetispeed(&mut t, rate) != 0 || libc::cfsetospeed(&mut t, rate) != 0 {
                    return Err(last());
                }
                if libc::tcsetattr(f, libc::TCSANOW, &t) != 0 {
                    return Err(last());
                }
                let mut back: libc::termios = std::mem::zeroed();
                if libc::tcgetattr(f, &mut back) != 0 {
                    return Err(last());
                }
                if libc::cfgetospeed(&back) != rate || libc::cfgetispeed(&back) != rate {
                    // A pseudo-terminal has no line rate; qemu-user also drops the high-rate
                    // constants when it converts termios. Anything else must take the rate.
                    if !is_pty(f) {
                        return Err(std::io::Error::other(format!(
                            "{path}: the {baud} baud setting did not apply"
                        )));
                    }
                }
            }
            let port = native(|| builder.open_native(), fd);
            SerialStream::try_from(port).map_err(std::io::Error::from)
        }
    }
}
