//! End-to-end tests through the `gazegate` binary.
mod controller;
