//! TMF host harness.
