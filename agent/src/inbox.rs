//! The robot's messages on their way from Zenoh's network thread to the node.
//!
//! A subscriber callback only copies a message in (its topic, when it came, its encoding and
//! its bytes, into buffers reused from one hand-over to the next). The thread that brings a
//! message arriving a batch period (a quarter of a second) after the oldest one waiting hands
//! them all to the node, in arrival order, and the live records made meanwhile go out: the
//! node runs a quarter of a second of messages in one go, its code and state warm in the
//! processor's caches, rather than once per message after the network stack has evicted them,
//! and no thread is woken for it. The agent's loop takes what is left at each status tick
//! (a robot that fell silent), and any other event first takes the messages before it.
//!
//! The inbox is bounded: once it holds [`Inbox::FULL_MESSAGES`] messages or
//! [`Inbox::FULL_BYTES`] bytes, it is handed over at once (nothing is dropped, and nothing
//! waits long); a message larger than that (a map) is not copied at all but handed over
//! directly, after those waiting.

use std::time::{Duration, Instant};

use fleet_core::topics::Topic;
use zenoh::bytes::Encoding;

/// One message waiting: its bytes are `bytes[start..end]` of its [`Messages`].
#[derive(Debug, Clone)]
pub struct Arrival {
    pub topic: Topic,
    /// When it came (the node's clock).
    pub at: Instant,
    /// When it came, seconds since the Unix epoch (the records' wall time).
    pub received: f64,
    /// Its encoding, an index into [`Messages::encodings`].
    encoding: usize,
    start: usize,
    end: usize,
}

/// Messages in arrival order, with their bytes.
#[derive(Debug, Default)]
pub struct Messages {
    arrivals: Vec<Arrival>,
    bytes: Vec<u8>,
    /// The encodings of the messages and their names: a robot's messages come with a few,
    /// named once each per hand-over rather than at every message.
    encodings: Vec<(Encoding, String)>,
}

impl Messages {
    pub fn is_empty(&self) -> bool {
        self.arrivals.is_empty()
    }

    pub fn len(&self) -> usize {
        self.arrivals.len()
    }

    /// The messages, in arrival order, with their bytes and their encoding's name.
    pub fn iter(&self) -> impl Iterator<Item = (&Arrival, &[u8], &str)> {
        self.arrivals.iter().map(|a| {
            let encoding = self.encodings.get(a.encoding).map_or("", |(_, n)| n);
            (a, &self.bytes[a.start..a.end], encoding)
        })
    }

    /// Empties it, keeping its buffers for the next messages.
    pub fn clear(&mut self) {
        self.arrivals.clear();
        self.bytes.clear();
        self.encodings.clear();
    }
}

/// Messages waiting for the node, in arrival order.
#[derive(Debug)]
pub struct Inbox {
    /// How long the oldest message waits for those after it.
    period: Duration,
    waiting: Messages,
}

impl Inbox {
    /// Messages that make a full inbox.
    pub const FULL_MESSAGES: usize = 512;
    /// Bytes that make a full inbox; a message this large or larger is not copied in.
    pub const FULL_BYTES: usize = 1 << 20;
    /// Distinct encodings kept named; beyond them (a hostile peer's) the inbox is full.
    pub const MAX_ENCODINGS: usize = 32;

    /// An empty inbox whose messages wait at most about `period` (zero: none waits).
    pub fn new(period: Duration) -> Inbox {
        Inbox {
            period,
            waiting: Messages::default(),
        }
    }

    /// Whether `payload` is too large to wait here: it goes to the node directly.
    pub fn too_large(payload: &[u8]) -> bool {
        payload.len() >= Self::FULL_BYTES
    }

    /// Copies a message in; whether the inbox is to be handed over now: it is full, or the
    /// oldest message came a period or more before this one.
    pub fn push(
        &mut self,
        topic: Topic,
        at: Instant,
        received: f64,
        encoding: &Encoding,
        payload: &[u8],
    ) -> bool {
        let w = &mut self.waiting;
        let encoding = match w.encodings.iter().position(|(e, _)| e == encoding) {
            Some(i) => i,
            None => {
                w.encodings.push((encoding.clone(), encoding.to_string()));
                w.encodings.len() - 1
            }
        };
        let start = w.bytes.len();
        w.bytes.extend_from_slice(payload);
        w.arrivals.push(Arrival {
            topic,
            at,
            received,
            encoding,
            start,
            end: w.bytes.len(),
        });
        let oldest = w.arrivals.first().map_or(at, |a| a.at);
        self.is_full() || at.saturating_duration_since(oldest) >= self.period
    }

    /// Whether it holds enough to be handed over at once.
    pub fn is_full(&self) -> bool {
        let w = &self.waiting;
        w.arrivals.len() >= Self::FULL_MESSAGES
            || w.bytes.len() >= Self::FULL_BYTES
            || w.encodings.len() >= Self::MAX_ENCODINGS
    }

    pub fn is_empty(&self) -> bool {
        self.waiting.is_empty()
    }

    /// The messages waiting, leaving `spare`'s buffers (emptied) in their place.
    pub fn take(&mut self, mut spare: Messages) -> Messages {
        spare.clear();
        std::mem::replace(&mut self.waiting, spare)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOUR: Duration = Duration::from_secs(3600);

    #[test]
    fn messages_come_out_in_arrival_order_with_their_bytes_and_encoding() {
        let mut inbox = Inbox::new(HOUR);
        let t0 = Instant::now();
        let cdr = Encoding::APPLICATION_CDR;
        let json = Encoding::APPLICATION_JSON;
        assert!(!inbox.push(Topic::Odometry, t0, 1.0, &cdr, &[1, 2, 3]));
        assert!(!inbox.push(Topic::Tf, t0, 2.0, &json, &[]));
        assert!(!inbox.push(Topic::Odometry, t0, 3.0, &cdr, &[4]));
        let taken = inbox.take(Messages::default());
        assert!(inbox.is_empty());
        let got: Vec<(Topic, f64, Vec<u8>, String)> = taken
            .iter()
            .map(|(a, b, e)| (a.topic, a.received, b.to_vec(), e.to_owned()))
            .collect();
        assert_eq!(
            got,
            vec![
                (Topic::Odometry, 1.0, vec![1, 2, 3], cdr.to_string()),
                (Topic::Tf, 2.0, vec![], json.to_string()),
                (Topic::Odometry, 3.0, vec![4], cdr.to_string()),
            ]
        );
        assert_eq!(taken.encodings.len(), 2, "each encoding named once");
        // The buffers taken go back in as the spare, emptied, and are reused.
        let (bytes, arrivals) = (taken.bytes.capacity(), taken.arrivals.capacity());
        assert!(inbox.take(taken).is_empty());
        assert!(inbox.is_empty());
        assert_eq!(inbox.waiting.bytes.capacity(), bytes);
        assert_eq!(inbox.waiting.arrivals.capacity(), arrivals);
        assert!(!inbox.push(Topic::Odometry, t0, 4.0, &cdr, &[5]));
        assert_eq!(inbox.take(Messages::default()).len(), 1);
    }

    #[test]
    fn an_inbox_is_handed_over_a_period_after_its_oldest_message() {
        let period = Duration::from_millis(250);
        let mut inbox = Inbox::new(period);
        let t0 = Instant::now();
        let cdr = Encoding::APPLICATION_CDR;
        assert!(!inbox.push(Topic::Odometry, t0, 0.0, &cdr, &[]));
        let just_before = t0 + period - Duration::from_millis(1);
        assert!(!inbox.push(Topic::Odometry, just_before, 0.0, &cdr, &[]));
        assert!(inbox.push(Topic::Odometry, t0 + period, 0.0, &cdr, &[]));
        // Once taken, the period counts from the next message.
        assert_eq!(inbox.take(Messages::default()).len(), 3);
        assert!(!inbox.push(Topic::Odometry, t0 + period, 0.0, &cdr, &[]));
        // A clock that went back (it never does) hands nothing over.
        assert!(!inbox.push(Topic::Odometry, t0, 0.0, &cdr, &[]));
        // No period: every message is handed over at once.
        let mut at_once = Inbox::new(Duration::ZERO);
        assert!(at_once.push(Topic::Odometry, t0, 0.0, &cdr, &[]));
    }

    #[test]
    fn an_inbox_is_full_by_messages_bytes_or_encodings() {
        let t0 = Instant::now();
        let cdr = Encoding::APPLICATION_CDR;

        let mut by_count = Inbox::new(HOUR);
        for i in 1..=Inbox::FULL_MESSAGES {
            let full = by_count.push(Topic::Odometry, t0, 0.0, &cdr, &[0; 8]);
            assert_eq!(full, i == Inbox::FULL_MESSAGES, "message {i}");
        }

        let mut by_bytes = Inbox::new(HOUR);
        let half = vec![0u8; Inbox::FULL_BYTES / 2];
        assert!(!by_bytes.push(Topic::Costmap, t0, 0.0, &cdr, &half));
        assert!(!by_bytes.push(Topic::Costmap, t0, 0.0, &cdr, &half[1..]));
        assert!(by_bytes.push(Topic::Costmap, t0, 0.0, &cdr, &[0]));
        assert!(Inbox::too_large(&vec![0u8; Inbox::FULL_BYTES]));
        assert!(!Inbox::too_large(&half));

        let mut by_encodings = Inbox::new(HOUR);
        for i in 1..=Inbox::MAX_ENCODINGS {
            let e = Encoding::APPLICATION_CDR.with_schema(format!("type{i}"));
            let full = by_encodings.push(Topic::Odometry, t0, 0.0, &e, &[]);
            assert_eq!(full, i == Inbox::MAX_ENCODINGS, "encoding {i}");
        }
    }
}
