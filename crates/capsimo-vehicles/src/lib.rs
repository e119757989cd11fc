//! Built-in dynamic vehicle models. They implement `capsimo::model::DynamicModel`; nothing in `capsimo` knows their insides.
#![forbid(unsafe_code)]
