//! The SPSC rings never block: full drops and counts, empty returns None.

use npidd::rt::ring;

#[derive(Clone, Copy, Debug, PartialEq)]
struct Msg(u64);

#[test]
fn full_ring_drops_and_counts() {
    let (mut tx, mut rx) = ring::channel::<Msg>(4);
    assert_eq!(tx.capacity(), 4);
    for i in 0..4 {
        assert!(tx.push(Msg(i)));
    }
    assert!(!tx.push(Msg(99)));
    assert!(!tx.push(Msg(100)));
    assert_eq!((tx.pushed(), tx.dropped()), (4, 2));
    assert_eq!((rx.producer_pushed(), rx.producer_dropped()), (4, 2));
    assert_eq!(rx.len(), 4);
    for i in 0..4 {
        assert_eq!(rx.pop(), Some(Msg(i)), "order kept, drops are the newest");
    }
    assert_eq!(rx.pop(), None);
    assert!(rx.is_empty());
    assert!(tx.push(Msg(5)));
}

#[test]
fn pop_latest_keeps_the_newest() {
    let (mut tx, mut rx) = ring::channel::<Msg>(8);
    assert_eq!(rx.pop_latest(), None);
    for i in 0..5 {
        tx.push(Msg(i));
    }
    assert_eq!(rx.pop_latest(), Some((Msg(4), 4)));
    assert!(rx.is_empty());
}

#[test]
fn drain_is_bounded() {
    let (mut tx, mut rx) = ring::channel::<Msg>(8);
    for i in 0..6 {
        tx.push(Msg(i));
    }
    let mut got = Vec::new();
    assert_eq!(rx.drain_up_to(4, |m| got.push(m.0)), 4);
    assert_eq!(got, [0, 1, 2, 3]);
    assert_eq!(rx.drain_up_to(10, |m| got.push(m.0)), 2);
    assert_eq!(rx.popped(), 6);
}

#[test]
fn across_threads_nothing_is_lost_or_reordered_except_counted_drops() {
    const N: u64 = 100_000;
    let (mut tx, mut rx) = ring::channel::<Msg>(64);
    let prod = std::thread::spawn(move || {
        for i in 0..N {
            tx.push(Msg(i));
        }
        (tx.pushed(), tx.dropped())
    });
    let mut last = None;
    let mut got = 0u64;
    loop {
        match rx.pop() {
            Some(Msg(i)) => {
                assert!(last.is_none_or(|l| i > l), "order");
                last = Some(i);
                got += 1;
            }
            None if rx.is_abandoned() && rx.is_empty() => break,
            None => std::thread::yield_now(),
        }
    }
    let (pushed, dropped) = prod.join().unwrap();
    assert_eq!(pushed + dropped, N);
    assert_eq!(got, pushed);
}

#[test]
fn abandonment_is_visible() {
    let (tx, rx) = ring::channel::<Msg>(2);
    drop(rx);
    assert!(tx.is_abandoned());
}
