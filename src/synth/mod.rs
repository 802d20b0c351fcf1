//! Synthetic data generator (docs/synth.md).

pub mod language;
