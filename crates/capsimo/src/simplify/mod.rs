//! Model simplification (paper Sections 3.3–3.7): steady-state detection, grids,
//! warm-start chains, region limits, validation and refinement.

pub mod chain;
pub mod generate;
pub mod grid;
pub mod journal;
pub mod progress;
pub mod steady;
#[doc(hidden)]
pub mod testmodel;
pub mod validate;

pub use generate::{generate, model_gears, Job, MapReport, RoundReport, SimplifyOutcome, SimplifyReport};
pub use grid::{MapGrid, MapKind};
pub use progress::{Observer, Progress, Silent};
pub use validate::{fit_percent, Validation, ValidationTrace};
