//! # fleet-fuzz
//!
//! The fuzz harness of fleet-eval, on the stable toolchain: proptest strategies that turn
//! valid inputs (seeds) into hostile ones, and the fuzz tests in `tests/` that feed them to
//! everything that reads bytes from outside (topic decoding into the distance field, run logs,
//! maps, archives and their recovery, bag replay, the aggregator's intake, query parameters).
//!
//! Each case takes one seed and applies a few mutations: bit flips, bytes set, runs of bytes
//! inserted or removed, the input cut short, and 32-bit words overwritten with the values that
//! break length and size fields (0, 1, 2^16, 2^26, 2^31 - 1, 2^32 - 1...). Plain random bytes
//! come too, one case in eight. The number of cases is `FLEET_FUZZ_CASES` (default: the short
//! budget that `cargo test` runs).
//!
//! ```
//! use fleet_fuzz::{config, mutated};
//! use proptest::prelude::*;
//! use proptest::test_runner::TestRunner;
//!
//! let mut runner = TestRunner::new(config(64));
//! runner
//!     .run(&mutated(vec![b"1 2 3".to_vec()]), |bytes| {
//!         let _ = std::str::from_utf8(&bytes); // the code under test: must not panic
//!         Ok(())
//!     })
//!     .unwrap();
//! ```

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::Config;

/// The proptest configuration of a fuzz test: `FLEET_FUZZ_CASES` cases, or `default` (the
/// budget of a plain `cargo test`); no shrinking beyond a few seconds, and failures saved.
pub fn config(default: u32) -> Config {
    let cases = std::env::var("FLEET_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default);
    Config {
        cases,
        max_shrink_time: 10_000,
        ..Config::default()
    }
}

/// Values that break the length and size fields of binary formats.
const INTERESTING: [u32; 10] = [
    0,
    1,
    2,
    0xff,
    1 << 16,
    1 << 26,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_fffe,
    0xffff_ffff,
];

/// One change to an input.
#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(Index, u8),
    SetByte(Index, u8),
    Insert(Index, Vec<u8>),
    Remove(Index, usize),
    Truncate(Index),
    SetWord(Index, u32),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        3 => (any::<Index>(), 0..8_u8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        3 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::SetByte(i, b)),
        1 => (any::<Index>(), proptest::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        1 => (any::<Index>(), 1..64_usize).prop_map(|(i, n)| Mutation::Remove(i, n)),
        1 => any::<Index>().prop_map(Mutation::Truncate),
        3 => (any::<Index>(), prop_oneof![
            3 => proptest::sample::select(INTERESTING.to_vec()),
            1 => any::<u32>(),
        ])
        .prop_map(|(i, w)| Mutation::SetWord(i, w)),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let len = bytes.len();
    match m {
        Mutation::FlipBit(i, bit) if len > 0 => bytes[i.index(len)] ^= 1 << bit,
        Mutation::SetByte(i, b) if len > 0 => bytes[i.index(len)] = *b,
        Mutation::Insert(i, more) => {
            let at = i.index(len + 1);
            bytes.splice(at..at, more.iter().copied());
        }
        Mutation::Remove(i, n) if len > 0 => {
            let at = i.index(len);
            bytes.drain(at..(at + n).min(len));
        }
        Mutation::Truncate(i) => bytes.truncate(i.index(len + 1)),
        Mutation::SetWord(i, w) if len >= 4 => {
            let at = i.index(len - 3);
            bytes[at..at + 4].copy_from_slice(&w.to_le_bytes());
        }
        _ => {}
    }
}

/// Inputs made from `seeds`: one seed with one to eight mutations, or (one case in eight)
/// random bytes.
pub fn mutated(seeds: Vec<Vec<u8>>) -> impl Strategy<Value = Vec<u8>> {
    assert!(!seeds.is_empty(), "mutated() needs at least one seed");
    let from_seed = (
        proptest::sample::select(seeds),
        proptest::collection::vec(mutation(), 1..8),
    )
        .prop_map(|(mut bytes, mutations)| {
            for m in &mutations {
                apply(&mut bytes, m);
            }
            bytes
        });
    prop_oneof![
        7 => from_seed,
        1 => proptest::collection::vec(any::<u8>(), 0..512),
    ]
}

/// Text made from `seeds` the same way, read back as UTF-8 where the bytes allow it (lossy).
pub fn mutated_text(seeds: Vec<String>) -> impl Strategy<Value = String> {
    mutated(seeds.into_iter().map(String::into_bytes).collect())
        .prop_map(|b| String::from_utf8_lossy(&b).into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest! {
        /// Mutations of any input, empty ones too, stay within its bounds.
        #[test]
        fn every_mutation_stays_in_bounds(
            len in 0..6_usize,
            mutations in proptest::collection::vec(mutation(), 1..16),
        ) {
            let mut bytes = vec![7_u8; len];
            for m in &mutations {
                apply(&mut bytes, m);
            }
        }
    }
}
