//! Workspace root package: holds the conformance tests in `tests/` and the criterion benches in `benches/`.
