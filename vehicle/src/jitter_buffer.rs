//! The jitter buffer (SPEC section 3): every valid command waits for its
//! apply time, whatever order the commands arrive in. A plain struct, time an
//! argument (vehicle clock). Validation (finite values, apply lead), streams
//! and modes stay in the motor loop; this owns the ordering and the fate of
//! each command that passes validation.
//!
//! Lifecycle: [`JitterBuffer::insert`] classifies by sequence (a 1024-value
//! [`SeqWindow`]) and files the command under `(apply_at_vehicle, seq)`;
//! [`JitterBuffer::pop_due`] moves the latest due command to the *held*
//! slot; the motor loop takes it with [`JitterBuffer::take_held`] when it may
//! act (at once in Remote, after the hand-back hold-off in failsafe). The
//! latest `(apply time, seq)` that has come due is the *frontier*: nothing
//! ordered before it acts any more, so the acting apply time never goes back.

use std::collections::BTreeMap;
use teleop_protocol::{Command, CommandMode, GroundId, SeqWindow, Time, WindowVerdict};

/// Most commands waiting; when full the earliest due is dropped (superseded).
/// Bounds memory against a flood of far-ahead commands.
pub const MAX_PENDING: usize = 4096;

/// A command as the buffer keeps it and the motor loop acts on it: every
/// field of [`Command`] but its repeats (`earlier`), which the motor loop
/// unpacks into commands of their own on arrival. 72 bytes instead of 648,
/// so the buffer's B-tree moves a tenth of the bytes when an entry comes
/// due.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BufferedCommand {
    pub seq: u64,
    pub issue_time_ground: Time,
    pub ground_id: GroundId,
    pub apply_at_vehicle: Time,
    pub thrust_n: f64,
    pub torque_body_nm: [f64; 3],
    pub mode: CommandMode,
}

impl From<&Command> for BufferedCommand {
    fn from(cmd: &Command) -> BufferedCommand {
        BufferedCommand {
            seq: cmd.seq,
            issue_time_ground: cmd.issue_time_ground,
            ground_id: cmd.ground_id,
            apply_at_vehicle: cmd.apply_at_vehicle,
            thrust_n: cmd.thrust_n,
            torque_body_nm: cmd.torque_body_nm,
            mode: cmd.mode,
        }
    }
}

/// A command in the buffer, with when it arrived (vehicle clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pending {
    pub cmd: BufferedCommand,
    pub arrived_vehicle: Time,
}

impl Pending {
    /// It arrived after its apply time.
    pub fn arrived_late(&self) -> bool {
        self.arrived_vehicle > self.cmd.apply_at_vehicle
    }
}

/// Order of acting: apply time, then sequence (ties: the newer wins).
type Key = (Time, u64);

fn key(cmd: &BufferedCommand) -> Key {
    (cmd.apply_at_vehicle, cmd.seq)
}

/// What [`JitterBuffer::insert`] did with a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Waiting for its apply time.
    Waiting,
    /// Arrived after its apply time with nothing later acting or due: it is
    /// due at once (acts from the next step).
    Late,
    /// A disarm: it acts now; everything waiting or held was superseded.
    Disarm,
    /// An arm or a takeover: it acts now (the motor loop decides how); the
    /// commands waiting are left as they are.
    Immediate,
    /// Dropped: arrived after its apply time while a command with a later
    /// apply time was already acting or due (`cmd_late_dropped`).
    LateDropped,
    /// Dropped: numbered before a disarm already received, so it must not
    /// re-arm the motors (`cmd_superseded`).
    BehindDisarm,
    /// Dropped: its sequence was already received in this stream.
    Duplicate,
    /// Dropped: its sequence is below the window, too old to tell from a
    /// duplicate (`cmd_stale`).
    Stale,
    /// Dropped: its sequence jumps more than [`teleop_protocol::SEQ_MAX_STEP`] above the
    /// highest received (or above zero, the first of a stream): an absurd
    /// sequence that would otherwise freeze the stream (`cmd_invalid`).
    TooFarAhead,
}

impl Verdict {
    /// The first arrival of its sequence in the stream: evidence that the
    /// link is alive and a usable forward-delay measurement.
    pub fn first_arrival(self) -> bool {
        !matches!(self, Verdict::Duplicate | Verdict::Stale | Verdict::TooFarAhead)
    }
}

/// The buffer's counters (the motor loop adds received, invalid, applied, late).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct JitterCounters {
    /// Dropped: same sequence as one already received in the stream.
    pub duplicate: u64,
    /// Dropped: sequence below the window.
    pub stale: u64,
    /// Dropped: sequence more than [`teleop_protocol::SEQ_MAX_STEP`] above the highest.
    pub too_far_ahead: u64,
    /// First arrivals below the highest sequence already received
    /// (informative: they are not dropped for it).
    pub reordered: u64,
    /// Sequence numbers in the stream's range never received (yet).
    pub missing: u64,
    /// Dropped: late behind a later command acting or due.
    pub late_dropped: u64,
    /// Passed the window but never acted (see [`Verdict`] and [`JitterBuffer::pop_due`]).
    pub superseded: u64,
}

/// Commands waiting for their apply time, ordered by `(apply time, seq)`.
#[derive(Debug, Clone, Default)]
pub struct JitterBuffer {
    window: SeqWindow,
    /// Lowest sequence received in the stream: a reordered one below it
    /// opens gaps instead of filling one.
    lowest_seq: Option<u64>,
    pending: BTreeMap<Key, Pending>,
    /// The latest command that came due and has not acted yet.
    held: Option<Pending>,
    /// The latest key that came due (or the last disarm's).
    frontier: Option<Key>,
    /// Sequence of the newest disarm in the stream.
    disarm_seq: Option<u64>,
    counters: JitterCounters,
}

impl JitterBuffer {
    pub fn new() -> JitterBuffer {
        JitterBuffer::default()
    }

    /// Takes a command that passed validation, arriving at `now_vehicle`.
    pub fn insert(&mut self, now_vehicle: Time, cmd: &BufferedCommand) -> Verdict {
        let c = &mut self.counters;
        match self.window.check(cmd.seq) {
            WindowVerdict::Duplicate => {
                c.duplicate += 1;
                return Verdict::Duplicate;
            }
            WindowVerdict::TooOld => {
                c.stale += 1;
                return Verdict::Stale;
            }
            WindowVerdict::TooFarAhead => {
                c.too_far_ahead += 1;
                return Verdict::TooFarAhead;
            }
            WindowVerdict::Newest { skipped } => {
                c.missing += skipped;
                if self.lowest_seq.is_none() {
                    self.lowest_seq = Some(cmd.seq);
                }
            }
            WindowVerdict::Reordered => {
                c.reordered += 1;
                match self.lowest_seq {
                    // Below everything received: the values in between are now gaps.
                    Some(low) if cmd.seq < low => {
                        c.missing += low - cmd.seq - 1;
                        self.lowest_seq = Some(cmd.seq);
                    }
                    _ => c.missing = c.missing.saturating_sub(1),
                }
            }
        }
        let k = key(cmd);
        if cmd.mode == CommandMode::Disarm {
            self.drop_all();
            self.frontier = self.frontier.max(Some(k));
            self.disarm_seq = self.disarm_seq.max(Some(cmd.seq));
            return Verdict::Disarm;
        }
        if self.disarm_seq.is_some_and(|d| cmd.seq < d) {
            self.counters.superseded += 1;
            return Verdict::BehindDisarm;
        }
        if matches!(cmd.mode, CommandMode::Arm | CommandMode::Takeover) {
            return Verdict::Immediate;
        }
        let late = cmd.apply_at_vehicle < now_vehicle;
        if late {
            // Later than everything acting, held or already due, or it never acts.
            let due_latest = self.pending.range(..=(now_vehicle, u64::MAX)).next_back().map(|(k, _)| *k);
            if self.frontier.max(due_latest).is_some_and(|f| k < f) {
                self.counters.late_dropped += 1;
                return Verdict::LateDropped;
            }
        }
        let entry = Pending { cmd: *cmd, arrived_vehicle: now_vehicle };
        // Keys are unique within a stream (the window refuses repeats); a
        // replaced entry is still accounted for.
        if self.pending.insert(k, entry).is_some() {
            self.counters.superseded += 1;
        }
        if self.pending.len() > MAX_PENDING {
            self.pending.pop_first();
            self.counters.superseded += 1;
        }
        if late {
            Verdict::Late
        } else {
            Verdict::Waiting
        }
    }

    /// Moves every command due by `t` (apply time `<= t`) out of the buffer.
    /// The latest of them becomes the held command and is returned; the
    /// others, one ordered before the frontier, and a held one it replaces
    /// are superseded.
    pub fn pop_due(&mut self, t: Time) -> Option<Pending> {
        let mut winner: Option<Pending> = None;
        while let Some(entry) = self.pending.first_entry() {
            if entry.key().0 > t {
                break;
            }
            if winner.replace(entry.remove()).is_some() {
                self.counters.superseded += 1;
            }
        }
        let w = winner?;
        let k = key(&w.cmd);
        if self.frontier.is_some_and(|f| k <= f) {
            self.counters.superseded += 1;
            return None;
        }
        self.frontier = Some(k);
        if self.held.replace(w).is_some() {
            self.counters.superseded += 1;
        }
        Some(w)
    }

    /// The due command waiting to act (during failsafe, until hand-back).
    pub fn held(&self) -> Option<&Pending> {
        self.held.as_ref()
    }

    /// Takes the held command: the caller makes it act.
    pub fn take_held(&mut self) -> Option<Pending> {
        self.held.take()
    }

    /// A new stream (the ground restarted its numbering): forgets the
    /// sequence window, the frontier and the disarm; everything waiting or
    /// held is superseded.
    pub fn restart(&mut self) {
        self.drop_all();
        self.window.reset();
        self.lowest_seq = None;
        self.frontier = None;
        self.disarm_seq = None;
    }

    /// Supersedes everything waiting or held, keeping the stream's
    /// numbering (the motors stopped: nothing older may act after a re-arm).
    pub fn clear(&mut self) {
        self.drop_all();
    }

    /// Whether `seq` would be a first arrival (not a duplicate, not stale).
    pub fn is_new(&self, seq: u64) -> bool {
        self.window.peek(seq).accepted()
    }

    /// Commands waiting for their apply time (the held one excluded).
    pub fn pending_len(&self) -> usize {
        self.pending.len()
    }

    /// The waiting commands in acting order.
    pub fn pending(&self) -> impl Iterator<Item = &Pending> {
        self.pending.values()
    }

    pub fn counters(&self) -> JitterCounters {
        self.counters
    }

    fn drop_all(&mut self) {
        let held = u64::from(self.held.take().is_some());
        self.counters.superseded += self.pending.len() as u64 + held;
        self.pending.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_protocol::SEQ_MAX_STEP;

    fn ms(t: i64) -> Time {
        Time::from_millis(t)
    }

    fn cmd(seq: u64, apply_ms: i64) -> BufferedCommand {
        BufferedCommand {
            ground_id: 1,
            seq,
            issue_time_ground: Time::ZERO,
            apply_at_vehicle: ms(apply_ms),
            thrust_n: seq as f64,
            torque_body_nm: [0.0; 3],
            mode: CommandMode::Fly,
        }
    }

    fn pop(b: &mut JitterBuffer, t_ms: i64) -> Option<u64> {
        b.pop_due(ms(t_ms));
        b.take_held().map(|p| p.cmd.seq)
    }

    #[test]
    fn reordered_commands_come_due_in_apply_time_order() {
        let mut b = JitterBuffer::new();
        for (now, seq) in [(0, 3), (1, 1), (2, 4), (3, 2)] {
            assert_eq!(b.insert(ms(now), &cmd(seq, 10 * seq as i64)), Verdict::Waiting);
        }
        let c = b.counters();
        assert_eq!((c.reordered, c.missing), (2, 0));
        let due: Vec<_> = (10..=40).filter_map(|t| pop(&mut b, t)).collect();
        assert_eq!(due, [1, 2, 3, 4]);
        assert_eq!(b.counters().superseded, 0);
    }

    #[test]
    fn missing_counts_gaps_below_the_first_and_above() {
        let mut b = JitterBuffer::new();
        b.insert(ms(0), &cmd(5, 100));
        b.insert(ms(0), &cmd(9, 100)); // 6..8 missing
        assert_eq!(b.counters().missing, 3);
        b.insert(ms(0), &cmd(2, 100)); // 3, 4 missing too
        assert_eq!(b.counters().missing, 5);
        for seq in [3, 4, 6, 7, 8] {
            b.insert(ms(0), &cmd(seq, 100));
        }
        assert_eq!(b.counters().missing, 0);
        assert_eq!(b.insert(ms(0), &cmd(7, 100)), Verdict::Duplicate);
        b.insert(ms(0), &cmd(2000, 100));
        assert_eq!(b.insert(ms(0), &cmd(1, 100)), Verdict::Stale);
    }

    #[test]
    fn an_absurd_sequence_is_dropped_and_the_stream_goes_on() {
        let mut b = JitterBuffer::new();
        assert_eq!(b.insert(ms(0), &cmd(u64::MAX, 10)), Verdict::TooFarAhead, "first of a stream");
        assert_eq!(b.insert(ms(0), &cmd(1, 10)), Verdict::Waiting);
        assert_eq!(b.insert(ms(0), &cmd(u64::MAX, 15)), Verdict::TooFarAhead);
        assert_eq!(b.insert(ms(0), &cmd(2 + SEQ_MAX_STEP, 15)), Verdict::TooFarAhead);
        assert!(!Verdict::TooFarAhead.first_arrival());
        assert_eq!(b.insert(ms(0), &cmd(2, 20)), Verdict::Waiting);
        assert_eq!(b.insert(ms(0), &cmd(3, 30)), Verdict::Waiting);
        let c = b.counters();
        assert_eq!((c.too_far_ahead, c.missing, c.stale), (3, 0, 0));
        let due: Vec<_> = (10..=30).filter_map(|t| pop(&mut b, t)).collect();
        assert_eq!(due, [1, 2, 3]);
    }

    #[test]
    fn late_commands_act_unless_a_later_one_acts_or_is_due() {
        let mut b = JitterBuffer::new();
        b.insert(ms(0), &cmd(2, 20));
        assert_eq!(pop(&mut b, 20), Some(2));
        assert_eq!(b.insert(ms(25), &cmd(1, 10)), Verdict::LateDropped);
        assert_eq!(b.insert(ms(25), &cmd(4, 24)), Verdict::Late);
        // Due but not popped yet: an earlier late one is dropped at once.
        assert_eq!(b.insert(ms(25), &cmd(3, 22)), Verdict::LateDropped);
        assert_eq!(pop(&mut b, 25), Some(4));
        assert_eq!(b.counters().late_dropped, 2);
    }

    #[test]
    fn nothing_ordered_before_the_frontier_acts_and_held_ones_are_replaced() {
        let mut b = JitterBuffer::new();
        b.insert(ms(0), &cmd(2, 30));
        assert_eq!(pop(&mut b, 30), Some(2));
        // On time for its stamp, but due before the acting command: never acts.
        assert_eq!(b.insert(ms(0), &cmd(1, 20)), Verdict::Waiting);
        assert_eq!(pop(&mut b, 31), None);
        // Held (nobody takes it, as in failsafe) and replaced by a later one.
        b.insert(ms(31), &cmd(3, 40));
        b.insert(ms(31), &cmd(4, 50));
        assert_eq!(b.pop_due(ms(40)).map(|p| p.cmd.seq), Some(3));
        assert_eq!(b.pop_due(ms(50)).map(|p| p.cmd.seq), Some(4));
        assert_eq!(b.held().map(|p| p.cmd.seq), Some(4));
        assert_eq!(b.counters().superseded, 2);
        b.restart();
        assert_eq!((b.held(), b.counters().superseded), (None, 3));
        assert_eq!(b.insert(ms(60), &cmd(1, 70)), Verdict::Waiting);
    }

    #[test]
    fn commands_numbered_before_a_disarm_never_act() {
        let mut b = JitterBuffer::new();
        b.insert(ms(0), &cmd(1, 50));
        let mut disarm = cmd(3, 0);
        disarm.mode = CommandMode::Disarm;
        assert_eq!(b.insert(ms(5), &disarm), Verdict::Disarm);
        assert_eq!(b.insert(ms(6), &cmd(2, 60)), Verdict::BehindDisarm);
        assert_eq!(b.insert(ms(7), &cmd(4, 70)), Verdict::Waiting);
        assert_eq!(pop(&mut b, 100), Some(4));
        assert_eq!(b.counters().superseded, 2);
    }

    #[test]
    fn a_full_buffer_drops_the_earliest_due() {
        let mut b = JitterBuffer::new();
        for seq in 1..=MAX_PENDING as u64 + 1 {
            b.insert(ms(0), &cmd(seq, 1000 + seq as i64));
        }
        assert_eq!(b.pending_len(), MAX_PENDING);
        assert_eq!(b.pending().next().map(|p| p.cmd.seq), Some(2));
        assert_eq!(b.counters().superseded, 1);
    }
}
