//! Reports: plots (SVG/PNG), report.html, result writers.
#![forbid(unsafe_code)]
