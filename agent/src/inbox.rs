//! The robot's messages on their way from Zenoh's network thread to the node.
//!
//! A subscriber callback only copies a message in (its topic, when it came, its encoding and
//! its bytes, into buffers reused from one hand-over to the next); the agent's loop hands what
//! waits to the node in arrival order at each batch tick, before the tick itself. The node
//! then runs a quarter of a second of messages in one go, its code and state warm in the
//! processor's caches, rather than once per message after the network stack has evicted them.
//! The live records go out at the batch tick anyway, so they leave no later.
//!
//! The inbox is bounded: once it holds [`Inbox::FULL_MESSAGES`] messages or
//! [`Inbox::FULL_BYTES`] bytes, the thread that filled it hands it over itself, at once
//! (nothing is dropped, and nothing waits long); a message larger than that (a map) is not
//! copied at all but handed over directly, after those waiting.

use std::time::Instant;

use fleet_core::topics::Topic;
use zenoh::bytes::Encoding;

/// One message waiting: its bytes are `bytes[start..end]` of the inbox.
#[derive(Debug, Clone)]
pub struct Arrival {
    pub topic: Topic,
    /// When it came (the node's clock).
    pub at: Instant,
    /// When it came, seconds since the Unix epoch (the records' wall time).
    pub received: f64,
    /// Its encoding, an index into [`Inbox::encodings`].
    pub encoding: usize,
    start: usize,
    end: usize,
}

/// Messages waiting for the node, in arrival order.
#[derive(Debug, Default)]
pub struct Inbox {
    arrivals: Vec<Arrival>,
    bytes: Vec<u8>,
    /// The encodings of the messages waiting and their names: a robot's messages come with a
    /// few, named once each per hand-over rather than at every message.
    encodings: Vec<(Encoding, String)>,
}

impl Inbox {
    /// Messages that make a full inbox.
    pub const FULL_MESSAGES: usize = 512;
    /// Bytes that make a full inbox; a message this large or larger is not copied in.
    pub const FULL_BYTES: usize = 1 << 20;
    /// Distinct encodings kept named; beyond them (a hostile peer's) the inbox is full.
    pub const MAX_ENCODINGS: usize = 32;

    /// Whether `payload` is too large to wait here: it goes to the node directly.
    pub fn too_large(payload: &[u8]) -> bool {
        payload.len() >= Self::FULL_BYTES
    }

    /// Copies a message in; whether the inbox is now full (to be handed over at once).
    pub fn push(
        &mut self,
        topic: Topic,
        at: Instant,
        received: f64,
        encoding: &Encoding,
        payload: &[u8],
    ) -> bool {
        let encoding = match self.encodings.iter().position(|(e, _)| e == encoding) {
            Some(i) => i,
            None => {
                self.encodings
                    .push((encoding.clone(), encoding.to_string()));
                self.encodings.len() - 1
            }
        };
        let start = self.bytes.len();
        self.bytes.extend_from_slice(payload);
        self.arrivals.push(Arrival {
            topic,
            at,
            received,
            encoding,
            start,
            end: self.bytes.len(),
        });
        self.is_full()
    }

    /// Whether it holds enough to be handed over now.
    pub fn is_full(&self) -> bool {
        self.arrivals.len() >= Self::FULL_MESSAGES
            || self.bytes.len() >= Self::FULL_BYTES
            || self.encodings.len() >= Self::MAX_ENCODINGS
    }

    pub fn is_empty(&self) -> bool {
        self.arrivals.is_empty()
    }

    pub fn len(&self) -> usize {
        self.arrivals.len()
    }

    /// The messages waiting, in arrival order, with their bytes and their encoding's name.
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_come_out_in_arrival_order_with_their_bytes_and_encoding() {
        let mut inbox = Inbox::default();
        let t0 = Instant::now();
        let cdr = Encoding::APPLICATION_CDR;
        let json = Encoding::APPLICATION_JSON;
        assert!(!inbox.push(Topic::Odometry, t0, 1.0, &cdr, &[1, 2, 3]));
        assert!(!inbox.push(Topic::Tf, t0, 2.0, &json, &[]));
        assert!(!inbox.push(Topic::Odometry, t0, 3.0, &cdr, &[4]));
        let got: Vec<(Topic, f64, Vec<u8>, String)> = inbox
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
        assert_eq!(inbox.encodings.len(), 2, "each encoding named once");
        inbox.clear();
        assert!(inbox.is_empty());
        assert_eq!(inbox.iter().count(), 0);
        // Buffers are kept for the next messages.
        assert!(inbox.bytes.capacity() >= 4 && inbox.arrivals.capacity() >= 3);
    }

    #[test]
    fn an_inbox_is_full_by_messages_bytes_or_encodings() {
        let t0 = Instant::now();
        let cdr = Encoding::APPLICATION_CDR;

        let mut by_count = Inbox::default();
        for i in 1..=Inbox::FULL_MESSAGES {
            let full = by_count.push(Topic::Odometry, t0, 0.0, &cdr, &[0; 8]);
            assert_eq!(full, i == Inbox::FULL_MESSAGES, "message {i}");
        }

        let mut by_bytes = Inbox::default();
        let half = vec![0u8; Inbox::FULL_BYTES / 2];
        assert!(!by_bytes.push(Topic::Costmap, t0, 0.0, &cdr, &half));
        assert!(!by_bytes.push(Topic::Costmap, t0, 0.0, &cdr, &half[1..]));
        assert!(by_bytes.push(Topic::Costmap, t0, 0.0, &cdr, &[0]));
        assert!(Inbox::too_large(&vec![0u8; Inbox::FULL_BYTES]));
        assert!(!Inbox::too_large(&half));

        let mut by_encodings = Inbox::default();
        for i in 1..=Inbox::MAX_ENCODINGS {
            let e = Encoding::APPLICATION_CDR.with_schema(format!("type{i}"));
            let full = by_encodings.push(Topic::Odometry, t0, 0.0, &e, &[]);
            assert_eq!(full, i == Inbox::MAX_ENCODINGS, "encoding {i}");
        }
    }
}
