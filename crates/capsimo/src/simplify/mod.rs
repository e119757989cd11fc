//! Model simplification (paper Sections 3.3–3.7): steady-state detection, grids,
//! warm-start chains, region limits, validation and refinement.

pub mod steady;
