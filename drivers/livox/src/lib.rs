//! Livox driver: arrives with its own issue.
