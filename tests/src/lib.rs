//! End-to-end tests of fleet-eval across processes live in `tests/tests/`. This library holds
//! what they share.
