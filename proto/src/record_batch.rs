//! The binary form of a batch of live records: the ROS 2 message
//! `fleet_eval_msgs/msg/RecordBatch` ([`DEFINITION`]) in CDR, little-endian, with its
//! encapsulation header. Agents publish their [`SampleBatch`]es in it (Zenoh encoding
//! `application/cdr`, schema [`TYPE_NAME`]); the archive keeps each as it came, one MCAP
//! message a batch, and Foxglove, `ros2 bag` or the Python `mcap-ros2-support` decoder read it
//! from the definition in the file's schema.
//!
//! The records are in columns, one array a field, so that a batch compresses well and a
//! plot reads one field of every record (`/robot/records.d[:]`). A value that a [`Record`]
//! leaves undefined (`d`, `c`, the batch's `wall_offset`) is NaN; the people of the records
//! are flattened, `people[k]` of them at record `k` (the array is empty when no record has
//! any). Decoding checks that the columns agree before anything is built from them; the
//! values' bounds are [`crate::bounds::check_batch`]'s.
//!
//! ```
//! use fleet_proto::record_batch;
//! use fleet_proto::report::{Record, SampleBatch};
//!
//! let batch = SampleBatch {
//!     robot: "bot1".into(),
//!     run_id: "r1".into(),
//!     map: Some("office02".into()),
//!     seq: 0,
//!     records: vec![Record { t: 1.0, x: 2.0, d: None, c: Some(0.01), ..Record::default() }],
//!     dropped: 0,
//!     wall_offset: None,
//! };
//! let bytes = record_batch::encode(&batch)?;
//! assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
//! assert_eq!(record_batch::decode(&bytes)?, batch);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::bounds::{MAX_BATCH_RECORDS, MAX_PEOPLE};
use crate::report::{Person, Record, SampleBatch};
use crate::ros::{self, CdrError};

/// The ROS 2 type name of a batch.
pub const TYPE_NAME: &str = "fleet_eval_msgs/msg/RecordBatch";

/// The type name as `rmw_zenoh` and DDS spell it.
pub const DDS_TYPE_NAME: &str = "fleet_eval_msgs::msg::dds_::RecordBatch_";

/// The message definition (`ros2msg`): what an MCAP schema of this type holds.
pub const DEFINITION: &str = "\
# Live records of one run, in the order they were taken: one local-planning call a record,
# the fields of an MRPB log line, one array a field.
string robot
string run_id
# The map the run is on (empty: not known).
string map
# 0, 1, 2, ... per run: a gap means a batch was lost on the way.
uint64 seq
# Records of this run the agent could not publish so far (congestion).
uint64 dropped
# The agent's wall clock minus the robot's clock at the newest record, s (NaN: unknown).
float64 wall_offset
# Time on the robot's clock, s.
float64[] t
# Pose in the map frame, m and rad.
float64[] x
float64[] y
float64[] theta
# Measured velocities, m/s and rad/s.
float64[] v
float64[] omega
# Distance to the closest obstacle, m (NaN: the map has no obstacle).
float64[] d
# Planner compute time, s (NaN: no planner timing).
float64[] c
# People at each record (empty: nobody at any), then every person in record order, map frame.
uint16[] people
float64[] person_x
float64[] person_y
float64[] person_vx
float64[] person_vy
";

/// Why bytes are not a batch.
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    #[error("not a {TYPE_NAME}: {0}")]
    Cdr(#[from] CdrError),
    #[error("{TYPE_NAME} of {records} records has {len} values of {column}")]
    Column {
        column: &'static str,
        len: usize,
        records: usize,
    },
    #[error("{TYPE_NAME} holds {0} records (at most {MAX_BATCH_RECORDS})")]
    TooManyRecords(usize),
    #[error("{TYPE_NAME}: record {record} has {people} people (at most {MAX_PEOPLE})")]
    TooManyPeople { record: usize, people: usize },
}

/// The message, field by field in wire order.
#[derive(Serialize, Deserialize)]
struct Message {
    robot: String,
    run_id: String,
    map: String,
    seq: u64,
    dropped: u64,
    wall_offset: f64,
    t: Vec<f64>,
    x: Vec<f64>,
    y: Vec<f64>,
    theta: Vec<f64>,
    v: Vec<f64>,
    omega: Vec<f64>,
    d: Vec<f64>,
    c: Vec<f64>,
    people: Vec<u16>,
    person_x: Vec<f64>,
    person_y: Vec<f64>,
    person_vx: Vec<f64>,
    person_vy: Vec<f64>,
}

/// `None` as NaN.
fn nan_if_none(v: Option<f64>) -> f64 {
    v.unwrap_or(f64::NAN)
}

/// NaN as `None`.
fn none_if_nan(v: f64) -> Option<f64> {
    (!v.is_nan()).then_some(v)
}

/// The batch as CDR. A `Some(NaN)` (which no bound lets through) would read back as `None`.
pub fn encode(batch: &SampleBatch) -> Result<Vec<u8>, CdrError> {
    let n = batch.records.len();
    let column = |f: fn(&Record) -> f64| batch.records.iter().map(f).collect::<Vec<f64>>();
    let any_people = batch.records.iter().any(|r| !r.people.is_empty());
    let people = if any_people {
        batch
            .records
            .iter()
            .map(|r| u16::try_from(r.people.len()).unwrap_or(u16::MAX))
            .collect()
    } else {
        Vec::new()
    };
    let person = |f: fn(&Person) -> f64| {
        batch
            .records
            .iter()
            .flat_map(|r| r.people.iter().map(f))
            .collect::<Vec<f64>>()
    };
    let message = Message {
        robot: batch.robot.clone(),
        run_id: batch.run_id.clone(),
        map: batch.map.clone().unwrap_or_default(),
        seq: batch.seq,
        dropped: batch.dropped,
        wall_offset: nan_if_none(batch.wall_offset),
        t: column(|r| r.t),
        x: column(|r| r.x),
        y: column(|r| r.y),
        theta: column(|r| r.theta),
        v: column(|r| r.v),
        omega: column(|r| r.omega),
        d: column(|r| nan_if_none(r.d)),
        c: column(|r| nan_if_none(r.c)),
        people,
        person_x: person(|p| p.x),
        person_y: person(|p| p.y),
        person_vx: person(|p| p.vx),
        person_vy: person(|p| p.vy),
    };
    debug_assert_eq!(message.t.len(), n);
    ros::encode(&message)
}

/// The batch in `bytes`: every column as long as `t`, at most [`MAX_BATCH_RECORDS`] records
/// and [`MAX_PEOPLE`] people a record, as many people values as `people` counts.
pub fn decode(bytes: &[u8]) -> Result<SampleBatch, BatchError> {
    let m: Message = ros::decode(bytes)?;
    let n = m.t.len();
    if n > MAX_BATCH_RECORDS {
        return Err(BatchError::TooManyRecords(n));
    }
    let columns = [
        ("x", m.x.len()),
        ("y", m.y.len()),
        ("theta", m.theta.len()),
        ("v", m.v.len()),
        ("omega", m.omega.len()),
        ("d", m.d.len()),
        ("c", m.c.len()),
    ];
    for (column, len) in columns {
        if len != n {
            return Err(BatchError::Column {
                column,
                len,
                records: n,
            });
        }
    }
    if !m.people.is_empty() && m.people.len() != n {
        return Err(BatchError::Column {
            column: "people",
            len: m.people.len(),
            records: n,
        });
    }
    if let Some((record, &p)) = m
        .people
        .iter()
        .enumerate()
        .find(|(_, &p)| p as usize > MAX_PEOPLE)
    {
        return Err(BatchError::TooManyPeople {
            record,
            people: p as usize,
        });
    }
    let total: usize = m.people.iter().map(|&p| p as usize).sum();
    let person_columns = [
        ("person_x", m.person_x.len()),
        ("person_y", m.person_y.len()),
        ("person_vx", m.person_vx.len()),
        ("person_vy", m.person_vy.len()),
    ];
    for (column, len) in person_columns {
        if len != total {
            return Err(BatchError::Column {
                column,
                len,
                records: n,
            });
        }
    }
    let mut next_person = 0;
    let records = (0..n)
        .map(|k| {
            let count = m.people.get(k).map_or(0, |&p| p as usize);
            let people = (next_person..next_person + count)
                .map(|i| Person {
                    x: m.person_x[i],
                    y: m.person_y[i],
                    vx: m.person_vx[i],
                    vy: m.person_vy[i],
                })
                .collect();
            next_person += count;
            Record {
                t: m.t[k],
                x: m.x[k],
                y: m.y[k],
                theta: m.theta[k],
                v: m.v[k],
                omega: m.omega[k],
                d: none_if_nan(m.d[k]),
                c: none_if_nan(m.c[k]),
                people,
            }
        })
        .collect();
    Ok(SampleBatch {
        robot: m.robot,
        run_id: m.run_id,
        map: (!m.map.is_empty()).then_some(m.map),
        seq: m.seq,
        records,
        dropped: m.dropped,
        wall_offset: none_if_nan(m.wall_offset),
    })
}

/// What a batch's bytes say before its columns: whose it is and how many records it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header<'a> {
    pub robot: &'a str,
    pub run_id: &'a str,
    /// `None`: the map is not known (an empty string on the wire).
    pub map: Option<&'a str>,
    pub records: usize,
}

/// The header of the batch in `bytes`, its strings borrowed, and the length of its `t` column,
/// without decoding the rest (for a writer that files batches by robot, and a reader that
/// counts); the column's values must be there. [`decode`] checks everything.
pub fn header(bytes: &[u8]) -> Result<Header<'_>, BatchError> {
    let too_short = || BatchError::Cdr(CdrError::TooShort(bytes.len()));
    let little = match bytes.get(..2) {
        Some([0, 1]) => true,
        Some([0, 0]) => false,
        Some(&[a, b]) => return Err(BatchError::Cdr(CdrError::Encapsulation(a, b))),
        _ => return Err(too_short()),
    };
    let body = bytes.get(4..).ok_or_else(too_short)?;
    let u32_at = |at: usize| -> Option<u32> {
        let b: [u8; 4] = body.get(at..at.checked_add(4)?)?.try_into().ok()?;
        Some(if little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    };
    let align = |at: usize, to: usize| at.div_ceil(to) * to;
    let mut at = 0;
    // robot, run_id, map: a length (with the NUL), then the bytes and the NUL.
    let mut strings = [""; 3];
    for (k, field) in ["robot", "run_id", "map"].into_iter().enumerate() {
        at = align(at, 4);
        let len = u32_at(at).ok_or_else(too_short)? as usize;
        let text = body.get(at + 4..at + 4 + len).ok_or_else(too_short)?;
        // The last byte is the NUL; dropped whatever it is, as the CDR decoder drops it, so
        // that the header and `decode` read the same names.
        let text = text.split_last().map_or(&[][..], |(_, text)| text);
        strings[k] = std::str::from_utf8(text).map_err(|_| malformed(field, "is not UTF-8"))?;
        at = at + 4 + len;
    }
    // seq, dropped, wall_offset.
    at = align(at, 8) + 24;
    let n = u32_at(at).ok_or_else(too_short)? as usize;
    if n > MAX_BATCH_RECORDS {
        return Err(BatchError::TooManyRecords(n));
    }
    let values = align(at + 4, 8);
    if body.len() < values + n * 8 {
        return Err(too_short());
    }
    let [robot, run_id, map] = strings;
    Ok(Header {
        robot,
        run_id,
        map: (!map.is_empty()).then_some(map),
        records: n,
    })
}

fn malformed(field: &str, what: &str) -> BatchError {
    BatchError::Cdr(CdrError::Malformed(format!("{TYPE_NAME}.{field} {what}")))
}

/// How many records the batch in `bytes` holds ([`header`]).
pub fn count(bytes: &[u8]) -> Result<usize, BatchError> {
    header(bytes).map(|h| h.records)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch() -> SampleBatch {
        SampleBatch {
            robot: "bot1".into(),
            run_id: "run-7".into(),
            map: None,
            seq: 3,
            records: (0..4)
                .map(|k| Record {
                    t: 1_800_000_000.0 + k as f64 * 0.05,
                    x: -1.5 + k as f64,
                    y: 2.25,
                    theta: 0.1 * k as f64,
                    v: 0.5,
                    omega: -0.25,
                    d: (k != 1).then_some(0.75),
                    c: (k != 2).then_some(0.004),
                    people: (0..k)
                        .map(|i| Person {
                            x: i as f64,
                            y: -(i as f64),
                            vx: 0.5,
                            vy: k as f64,
                        })
                        .collect(),
                })
                .collect(),
            dropped: 9,
            wall_offset: Some(-12.5),
        }
    }

    #[test]
    fn a_batch_reads_back_bit_for_bit() {
        let b = batch();
        assert_eq!(decode(&encode(&b).unwrap()).unwrap(), b);
        let mut empty = b.clone();
        empty.records.clear();
        empty.map = Some("office02".into());
        assert_eq!(decode(&encode(&empty).unwrap()).unwrap(), empty);
        let mut nobody = b;
        nobody.records.iter_mut().for_each(|r| r.people.clear());
        assert_eq!(decode(&encode(&nobody).unwrap()).unwrap(), nobody);
    }

    /// The layout by hand: strings as a length with the NUL, each u64 and f64 aligned to 8
    /// from the start of the body, a sequence as its length then its values.
    #[test]
    fn the_wire_layout_is_cdr_field_by_field() {
        let b = SampleBatch {
            robot: "ab".into(),
            run_id: "r".into(),
            map: None,
            seq: 5,
            records: vec![Record {
                t: 1.0,
                d: None,
                ..Record::default()
            }],
            dropped: 0,
            wall_offset: None,
        };
        let bytes = encode(&b).unwrap();
        let body = &bytes[4..];
        // "ab\0" at 0..7, "r\0" at 8..14, "" at 16..21, padding to 24, seq at 24.
        assert_eq!(&body[0..4], &3u32.to_le_bytes());
        assert_eq!(&body[4..7], b"ab\0");
        assert_eq!(&body[8..12], &2u32.to_le_bytes());
        assert_eq!(&body[16..20], &1u32.to_le_bytes());
        assert_eq!(&body[24..32], &5u64.to_le_bytes());
        assert!(f64::from_le_bytes(body[40..48].try_into().unwrap()).is_nan());
        // t: a count of 1 at 48, padding, the value at 56.
        assert_eq!(&body[48..52], &1u32.to_le_bytes());
        assert_eq!(&body[56..64], &1.0f64.to_le_bytes());
    }

    #[test]
    fn columns_that_disagree_are_refused_with_the_column_named() {
        let b = batch();
        let mut m = Message {
            robot: b.robot.clone(),
            run_id: b.run_id.clone(),
            map: String::new(),
            seq: 0,
            dropped: 0,
            wall_offset: 0.0,
            t: vec![1.0, 2.0],
            x: vec![0.0; 2],
            y: vec![0.0; 2],
            theta: vec![0.0; 2],
            v: vec![0.0; 2],
            omega: vec![0.0],
            d: vec![0.0; 2],
            c: vec![0.0; 2],
            people: Vec::new(),
            person_x: Vec::new(),
            person_y: Vec::new(),
            person_vx: Vec::new(),
            person_vy: Vec::new(),
        };
        let err = decode(&ros::encode(&m).unwrap()).unwrap_err();
        assert!(err.to_string().contains("1 values of omega"), "{err}");
        m.omega = vec![0.0; 2];
        m.people = vec![0, 2];
        m.person_x = vec![1.0];
        let err = decode(&ros::encode(&m).unwrap()).unwrap_err();
        assert!(err.to_string().contains("values of person_x"), "{err}");
        m.people = vec![0, 65];
        let err = decode(&ros::encode(&m).unwrap()).unwrap_err();
        assert!(err.to_string().contains("65 people"), "{err}");
        m.people = vec![1];
        let err = decode(&ros::encode(&m).unwrap()).unwrap_err();
        assert!(err.to_string().contains("values of people"), "{err}");
    }

    #[test]
    fn the_header_names_the_batch_without_decoding_it() {
        let mut b = batch();
        b.map = Some("office02".into());
        let bytes = encode(&b).unwrap();
        let h = header(&bytes).unwrap();
        assert_eq!(
            (h.robot, h.run_id, h.map, h.records),
            (
                b.robot.as_str(),
                b.run_id.as_str(),
                b.map.as_deref(),
                b.records.len()
            )
        );
        b.map = None;
        b.robot = "r\u{e9}bot".into();
        let bytes = encode(&b).unwrap();
        let h = header(&bytes).unwrap();
        assert_eq!((h.robot, h.map), ("r\u{e9}bot", None));
        // A robot name that is not UTF-8: named in the error, and refused by decode too.
        let at = 4 + 4 + 1;
        let mut bad = bytes.clone();
        bad[at] = 0xff;
        let e = header(&bad).unwrap_err().to_string();
        assert!(e.contains("robot is not UTF-8"), "{e}");
        assert!(decode(&bad).is_err());
        // A NUL that is not one: dropped by both, as DDS peers' decoders do.
        let mut bad = bytes.clone();
        bad[4 + 4 + b.robot.len()] = b'x';
        assert_eq!(header(&bad).unwrap().robot, decode(&bad).unwrap().robot);
    }

    #[test]
    fn count_reads_the_number_of_records_without_decoding() {
        let b = batch();
        let bytes = encode(&b).unwrap();
        assert_eq!(count(&bytes).unwrap(), 4);
        let mut big = b.clone();
        big.robot = "a longer robot name".into();
        big.map = Some("m".into());
        big.records = vec![Record::default(); 300];
        assert_eq!(count(&encode(&big).unwrap()).unwrap(), 300);
        for cut in 0..bytes.len() {
            // Cut inside the header or the t column: an error; past it, the count.
            if let Ok(n) = count(&bytes[..cut]) {
                assert_eq!(n, 4);
                assert!(cut >= 4 + 64 + 32, "{cut}");
            }
        }
    }

    #[test]
    fn truncated_or_flipped_bytes_are_errors_never_panics() {
        let bytes = encode(&batch()).unwrap();
        for cut in 0..bytes.len() {
            let _ = decode(&bytes[..cut]);
            let _ = count(&bytes[..cut]);
        }
        for i in 0..bytes.len() {
            for bit in [0x01, 0x80] {
                let mut b = bytes.clone();
                b[i] ^= bit;
                let _ = decode(&b);
                let _ = count(&b);
            }
        }
        // A sequence claiming four billion values is refused, not allocated: t's count, after
        // "bot1" (0..9), "run-7" (12..22), "" (24..29), seq, dropped and wall_offset (32..56).
        let mut b = bytes.clone();
        assert_eq!(&b[4 + 56..4 + 60], &4u32.to_le_bytes());
        b[4 + 56..4 + 60].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode(&b).is_err());
    }
}
