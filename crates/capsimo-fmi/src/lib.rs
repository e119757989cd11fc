//! FMI 2.0 co-simulation: import any FMU as a `DynamicModel`, export built-in models as FMUs.
