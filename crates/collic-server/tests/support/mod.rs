//! Shared helpers of the integration tests.
#![allow(dead_code)]

pub mod http;
pub mod runner;
pub mod schema;
pub mod serve;
