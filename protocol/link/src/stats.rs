//! Counters of what a publisher sent and a subscriber received, dropped or missed.

use std::sync::atomic::{AtomicU64, Ordering};

use kubi_protocol::DropCounters;

/// What a publisher did.
#[derive(Debug, Default)]
pub struct PublisherStats {
    /// Messages handed to Zenoh.
    pub sent: AtomicU64,
    /// Bytes handed to Zenoh (envelope included).
    pub bytes: AtomicU64,
    /// Messages refused by the codec (invalid or oversized: a sender bug, never sent).
    pub encode_errors: AtomicU64,
    /// Zenoh refused the put (session closed).
    pub transport_errors: AtomicU64,
}

impl PublisherStats {
    pub fn sent(&self) -> u64 {
        self.sent.load(Ordering::Relaxed)
    }
}

/// What a subscriber saw.
#[derive(Debug, Default)]
pub struct SubscriberStats {
    /// Messages decoded and delivered to the queue.
    pub received: AtomicU64,
    /// Bytes of payload that arrived (valid or not).
    pub bytes: AtomicU64,
    /// Payloads dropped, by reason (decode failures and queue overflow).
    pub drops: DropCounters,
    /// Messages the publisher sent that never arrived, from gaps in the sequence numbers
    /// (congestion drops on the way). Assumes one publisher per key, which is true of every
    /// kubi key; a sequence that goes backwards (publisher restart) is not counted.
    pub missed: AtomicU64,
    last_seq: AtomicU64,
}

impl SubscriberStats {
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }

    pub fn missed(&self) -> u64 {
        self.missed.load(Ordering::Relaxed)
    }

    /// Note sequence number `seq` of a valid message; counts a gap if there is one.
    pub(crate) fn note_seq(&self, seq: u64) {
        // last_seq holds seq + 1 of the last message, 0 before the first.
        let prev = self.last_seq.swap(seq.saturating_add(1), Ordering::Relaxed);
        if prev != 0 && seq > prev {
            self.missed.fetch_add(seq - prev, Ordering::Relaxed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_counted_restarts_are_not() {
        let s = SubscriberStats::default();
        for seq in [0, 1, 2, 5, 6, 10] {
            s.note_seq(seq);
        }
        assert_eq!(s.missed(), 2 + 3);
        s.note_seq(0); // publisher restarted
        s.note_seq(1);
        assert_eq!(s.missed(), 5);
    }

    #[test]
    fn first_message_with_high_seq_is_not_a_gap() {
        let s = SubscriberStats::default();
        s.note_seq(1000);
        s.note_seq(1001);
        assert_eq!(s.missed(), 0);
    }
}
