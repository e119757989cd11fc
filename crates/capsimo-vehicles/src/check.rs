//! Range checks shared by the components' `validate`: every error names the file and the
//! field (`table.field`) at fault.

use crate::Error;

/// Checks the fields of one parameter table (`prefix`) of one file (`origin`).
pub(crate) struct Check<'a> {
    pub origin: &'a str,
    pub prefix: &'a str,
}

impl<'a> Check<'a> {
    pub fn new(origin: &'a str, prefix: &'a str) -> Self {
        Check { origin, prefix }
    }

    fn path(&self, field: &str) -> String {
        if self.prefix.is_empty() {
            field.to_string()
        } else {
            format!("{}.{field}", self.prefix)
        }
    }

    /// An error about `field`.
    pub fn bad(&self, field: &str, message: impl Into<String>) -> Error {
        Error::Param {
            file: self.origin.to_string(),
            field: self.path(field),
            message: message.into(),
        }
    }

    /// `v` finite and in the open interval (`lo`, `hi`).
    pub fn open(&self, field: &str, v: f64, lo: f64, hi: f64) -> Result<(), Error> {
        if v.is_finite() && v > lo && v < hi {
            Ok(())
        } else {
            Err(self.bad(field, format!("{v} is outside ({lo}, {hi})")))
        }
    }

    /// `v` finite and in [`lo`, `hi`).
    pub fn from(&self, field: &str, v: f64, lo: f64, hi: f64) -> Result<(), Error> {
        if v.is_finite() && v >= lo && v < hi {
            Ok(())
        } else {
            Err(self.bad(field, format!("{v} is outside [{lo}, {hi})")))
        }
    }

    /// `v` finite and in [`lo`, `hi`].
    pub fn closed(&self, field: &str, v: f64, lo: f64, hi: f64) -> Result<(), Error> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.bad(field, format!("{v} is outside [{lo}, {hi}]")))
        }
    }
}
