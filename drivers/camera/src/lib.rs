//! Camera drivers: arrive with their own issue.
