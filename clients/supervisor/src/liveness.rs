//! Pure liveness logic: combines iceoryx2 node liveness, the heartbeat deadline and the state
//! stream's freshness into one verdict, with transitions reported once.

/// The daemon's node as seen among the heartbeat service's nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeSeen {
    /// A daemon node whose process is alive.
    Alive,
    /// A daemon node whose process died without cleaning up (SIGKILL, crash).
    Dead,
    /// No daemon node (never started, exited cleanly, or already cleaned up).
    Absent,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeathCause {
    /// iceoryx2 reports the daemon's node dead (its process is gone).
    NodeDead,
    /// The daemon's node disappeared after having been seen.
    NodeGone,
    /// The node looks alive but neither heartbeats nor samples arrive (hung).
    Silent,
    /// A Stop request was not answered in time.
    StopUnanswered,
}

impl DeathCause {
    pub fn name(self) -> &'static str {
        match self {
            DeathCause::NodeDead => "node_dead",
            DeathCause::NodeGone => "node_gone",
            DeathCause::Silent => "heartbeat_and_stream_silent",
            DeathCause::StopUnanswered => "stop_unanswered",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// No daemon seen yet.
    Unknown,
    Alive,
    Dead(DeathCause),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    Up,
    Down(DeathCause),
}

#[derive(Debug, Clone)]
pub struct Liveness {
    pub status: Status,
    last_beat_s: Option<f64>,
    /// When the daemon went down (a restart needs evidence newer than this).
    down_at_s: Option<f64>,
    pub heartbeat_deadline_s: f64,
    pub stale_s: f64,
}

impl Liveness {
    pub fn new(heartbeat_deadline_s: f64, stale_s: f64) -> Self {
        Liveness {
            status: Status::Unknown,
            last_beat_s: None,
            down_at_s: None,
            heartbeat_deadline_s,
            stale_s,
        }
    }

    /// A heartbeat notification (BEAT or DEGRADED) arrived at `now_s`.
    pub fn beat(&mut self, now_s: f64) {
        self.last_beat_s = Some(now_s);
    }

    pub fn last_beat_s(&self) -> Option<f64> {
        self.last_beat_s
    }

    pub fn heartbeat_missed(&self, now_s: f64) -> bool {
        self.last_beat_s.is_none_or(|t| now_s - t > self.heartbeat_deadline_s)
    }

    fn down(&mut self, cause: DeathCause, now_s: f64) -> Option<Transition> {
        if matches!(self.status, Status::Dead(_)) {
            return None;
        }
        self.status = Status::Dead(cause);
        self.down_at_s = Some(now_s);
        Some(Transition::Down(cause))
    }

    /// An explicit verdict (an unanswered Stop).
    pub fn declare_dead(&mut self, cause: DeathCause, now_s: f64) -> Option<Transition> {
        self.down(cause, now_s)
    }

    /// Evaluates at `now_s`. `newest_sample_s`: when the newest state sample (any joint) arrived.
    pub fn evaluate(
        &mut self,
        now_s: f64,
        node: NodeSeen,
        newest_sample_s: Option<f64>,
    ) -> Option<Transition> {
        let after_down = |t: Option<f64>, down: Option<f64>| match (t, down) {
            (Some(t), Some(d)) => t > d,
            (Some(_), None) => true,
            _ => false,
        };
        let beat_fresh = !self.heartbeat_missed(now_s);
        let sample_fresh = newest_sample_s.is_some_and(|t| now_s - t <= self.stale_s);
        match self.status {
            Status::Alive => match node {
                NodeSeen::Dead => self.down(DeathCause::NodeDead, now_s),
                NodeSeen::Absent => self.down(DeathCause::NodeGone, now_s),
                NodeSeen::Alive if !beat_fresh && !sample_fresh => {
                    self.down(DeathCause::Silent, now_s)
                }
                NodeSeen::Alive => None,
            },
            Status::Unknown | Status::Dead(_) => {
                let evidence = (beat_fresh && after_down(self.last_beat_s, self.down_at_s))
                    || (sample_fresh && after_down(newest_sample_s, self.down_at_s));
                if node == NodeSeen::Alive && evidence {
                    self.status = Status::Alive;
                    Some(Transition::Up)
                } else if self.status == Status::Unknown && node == NodeSeen::Dead {
                    // Started after the daemon died: act on it too.
                    self.down(DeathCause::NodeDead, now_s)
                } else {
                    None
                }
            }
        }
    }
}
