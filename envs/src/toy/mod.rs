//! Tiny cooperative games for learning tests of mixers and learners.

pub mod two_step;

pub use two_step::TwoStepGame;
