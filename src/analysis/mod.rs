//! What a results folder shows: statistics over runs (`stats`, with the chapter's
//! claims as verdicts), the report (`report`: summary.md, summary.csv, claims.csv) and
//! the figures (`plot`), and what a `faces:DIR` source read (`faces`: the confusion
//! matrix, the effective social reward, the benefit-against-accuracy figure). The only module that uses the plotting and statistics crates.
//!
//! Not here: reading or writing trials.csv (`results`), running anything (`runs`).

pub mod faces;
pub mod plot;
pub mod report;
pub mod stats;
