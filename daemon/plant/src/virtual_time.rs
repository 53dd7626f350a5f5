//! The bus in-process: an in-memory transport for the async master, with the plant stepped in
//! virtual time by the caller. A 300 s run takes as long as its arithmetic.
//!
//! Replies are available to the master as soon as its request is written (virtual time does not
//! pass during a transaction unless the caller advances it), so a run is deterministic for a
//! seed.

use std::collections::VecDeque;
use std::io;
use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll, Waker};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};

use crate::actuator::Actuator;
use crate::bus::{Bus, Reply};

struct Shared<A> {
    bus: Bus<A>,
    to_master: VecDeque<u8>,
    reader: Option<Waker>,
    replies: Vec<Reply>,
    /// Virtual time (s) since construction.
    now_s: f64,
}

/// The bus, owned by the runner; [`VirtualBus::port`] gives the master's end.
pub struct VirtualBus<A> {
    shared: Arc<Mutex<Shared<A>>>,
}

/// The master's end of the in-memory line.
pub struct VirtualPort<A> {
    shared: Arc<Mutex<Shared<A>>>,
}

impl<A: Actuator> VirtualBus<A> {
    pub fn new(bus: Bus<A>) -> Self {
        VirtualBus {
            shared: Arc::new(Mutex::new(Shared {
                bus,
                to_master: VecDeque::with_capacity(4096),
                reader: None,
                replies: Vec::new(),
                now_s: 0.0,
            })),
        }
    }

    pub fn port(&self) -> VirtualPort<A> {
        VirtualPort { shared: Arc::clone(&self.shared) }
    }

    fn lock(&self) -> MutexGuard<'_, Shared<A>> {
        self.shared.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Advances every device and plant by `dt_s` of virtual time.
    pub fn advance(&self, dt_s: f64) {
        let mut s = self.lock();
        s.bus.advance(dt_s);
        s.now_s += dt_s;
    }

    pub fn now_s(&self) -> f64 {
        self.lock().now_s
    }

    /// Runs `f` on the bus (inspect a device, inject a fault).
    pub fn with<R>(&self, f: impl FnOnce(&mut Bus<A>) -> R) -> R {
        f(&mut self.lock().bus)
    }
}

impl<A: Actuator> AsyncWrite for VirtualPort<A> {
    fn poll_write(
        self: Pin<&mut Self>,
        _cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let mut guard = self.shared.lock().unwrap_or_else(|p| p.into_inner());
        let s = &mut *guard;
        s.replies.clear();
        s.bus.receive(buf, &mut s.replies);
        for r in s.replies.drain(..) {
            s.to_master.extend(r.bytes);
        }
        if !s.to_master.is_empty() {
            if let Some(w) = s.reader.take() {
                w.wake();
            }
        }
        Poll::Ready(Ok(buf.len()))
    }
    fn poll_flush(self: Pin<&mut Self>, _cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Poll::Ready(Ok(()))
    }
    fn poll_shutdown(self: Pin<&mut Self>, _cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Poll::Ready(Ok(()))
    }
}

impl<A: Actuator> AsyncRead for VirtualPort<A> {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let mut s = self.shared.lock().unwrap_or_else(|p| p.into_inner());
        if s.to_master.is_empty() {
            s.reader = Some(cx.waker().clone());
            return Poll::Pending;
        }
        let n = buf.remaining().min(s.to_master.len());
        let (a, b) = s.to_master.as_slices();
        let from_a = n.min(a.len());
        buf.put_slice(&a[..from_a]);
        buf.put_slice(&b[..n - from_a]);
        s.to_master.drain(..n);
        Poll::Ready(Ok(()))
    }
}

/// Waiting in virtual time: a bus sequence's pauses advance the plant.
pub struct Advance<'a, A>(pub &'a VirtualBus<A>);

impl<A: Actuator> dynamixel::sequence::Pause for Advance<'_, A> {
    async fn pause(&mut self, d: std::time::Duration) -> bool {
        self.0.advance(d.as_secs_f64());
        true
    }
}
