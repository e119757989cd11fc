//! capsimo: the method of Murgovski, Sjöberg & Fredriksson (2011) as a library.
//!
//! The crate knows nothing about the inside of any vehicle model: everything it
//! learns, it learns through [`model::DynamicModel`], the black-box boundary.
#![forbid(unsafe_code)]

pub mod error;
pub mod estimate;
pub mod io;
pub mod model;
pub mod plausible;
pub mod study;

pub use error::{Error, Result};
pub mod cycle;
pub mod map;
pub mod optimize;
pub mod pipeline;
pub mod quasistatic;
pub mod sim;
pub mod simplify;
