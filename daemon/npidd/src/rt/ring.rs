//! Non-blocking SPSC rings between the RT thread and the IPC thread (ARCHITECTURE.md §4, step 5).
//!
//! A thin wrapper over [`rtrb`] (a wait-free single-producer single-consumer ring, preallocated
//! at construction). Used both ways: RT -> IPC for the per-cycle state samples, IPC -> RT for
//! setpoints and commands. [`Producer::push`] never blocks: when the ring is full the value is
//! dropped and counted. [`Consumer::pop`] never blocks. `T: Copy`, so neither side ever runs a
//! destructor (or frees memory) for a message.
//!
//! The counters are single-writer atomics (plain relaxed stores by their owner, no read-modify-
//! write, no lock), readable from the other side: the IPC thread can report how many state
//! samples the RT thread had to drop because it was too slow to drain them.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

#[derive(Debug, Default)]
struct Counters {
    pushed: AtomicU64,
    dropped: AtomicU64,
}

/// The sending half. Owned by one thread.
#[derive(Debug)]
pub struct Producer<T> {
    inner: rtrb::Producer<T>,
    counters: Arc<Counters>,
    pushed: u64,
    dropped: u64,
}

/// The receiving half. Owned by one thread.
#[derive(Debug)]
pub struct Consumer<T> {
    inner: rtrb::Consumer<T>,
    counters: Arc<Counters>,
    popped: u64,
}

/// A ring of `capacity` slots (allocated here, never again).
pub fn channel<T: Copy + Send + 'static>(capacity: usize) -> (Producer<T>, Consumer<T>) {
    let (p, c) = rtrb::RingBuffer::new(capacity.max(1));
    let counters = Arc::new(Counters::default());
    (
        Producer { inner: p, counters: counters.clone(), pushed: 0, dropped: 0 },
        Consumer { inner: c, counters, popped: 0 },
    )
}

impl<T: Copy + Send + 'static> Producer<T> {
    /// Push `value` if there is room; otherwise drop it and count the drop. Never blocks.
    /// Returns whether it was queued.
    #[inline]
    pub fn push(&mut self, value: T) -> bool {
        match self.inner.push(value) {
            Ok(()) => {
                self.pushed += 1;
                self.counters.pushed.store(self.pushed, Ordering::Relaxed);
                true
            }
            Err(rtrb::PushError::Full(_)) => {
                self.dropped += 1;
                self.counters.dropped.store(self.dropped, Ordering::Relaxed);
                false
            }
        }
    }

    /// Values queued since creation.
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// Values dropped because the ring was full, since creation.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Free slots now.
    pub fn free_slots(&self) -> usize {
        self.inner.slots()
    }

    /// The ring's capacity.
    pub fn capacity(&self) -> usize {
        self.inner.buffer().capacity()
    }

    /// Whether the consumer is gone.
    pub fn is_abandoned(&self) -> bool {
        self.inner.is_abandoned()
    }
}

impl<T: Copy + Send + 'static> Consumer<T> {
    /// The oldest queued value, if any. Never blocks.
    #[inline]
    pub fn pop(&mut self) -> Option<T> {
        let v = self.inner.pop().ok()?;
        self.popped += 1;
        Some(v)
    }

    /// Pop everything queued now and return the newest value and how many older ones were
    /// discarded (latest-wins, for setpoints). Bounded by the number queued at the call.
    #[inline]
    pub fn pop_latest(&mut self) -> Option<(T, usize)> {
        let n = self.inner.slots();
        let mut last = None;
        for _ in 0..n {
            match self.pop() {
                Some(v) => last = Some(v),
                None => break,
            }
        }
        last.map(|v| (v, n - 1))
    }

    /// Pop at most `max` values, handing each to `f`; returns how many. Never blocks.
    #[inline]
    pub fn drain_up_to(&mut self, max: usize, mut f: impl FnMut(T)) -> usize {
        let mut n = 0;
        while n < max {
            match self.pop() {
                Some(v) => {
                    f(v);
                    n += 1;
                }
                None => break,
            }
        }
        n
    }

    /// Values queued now.
    pub fn len(&self) -> usize {
        self.inner.slots()
    }

    /// Whether nothing is queued now.
    pub fn is_empty(&self) -> bool {
        self.inner.is_empty()
    }

    /// Values popped since creation.
    pub fn popped(&self) -> u64 {
        self.popped
    }

    /// Values the producer has queued, as last published by it.
    pub fn producer_pushed(&self) -> u64 {
        self.counters.pushed.load(Ordering::Relaxed)
    }

    /// Values the producer dropped on a full ring, as last published by it.
    pub fn producer_dropped(&self) -> u64 {
        self.counters.dropped.load(Ordering::Relaxed)
    }

    /// Whether the producer is gone.
    pub fn is_abandoned(&self) -> bool {
        self.inner.is_abandoned()
    }
}
