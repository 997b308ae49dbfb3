//! The live MAVLink source: `onboard run --source mavlink:udpin:HOST:PORT`,
//! `mavlink:tcp:HOST:PORT` or `mavlink:serial:DEVICE:BAUD` (the `mavlink` crate, ArduPilot's
//! dialect, which contains the common one).
//!
//! A thread receives the autopilot's messages, asks for the rates the estimators need
//! (`SET_MESSAGE_INTERVAL`, again every 10 s for a message below half its rate), turns the
//! messages into frames ([`assemble`]) and hands them to the node through a bounded queue.
//! Every 5 s it logs what it receives and at what rate. A link that goes quiet is logged as
//! lost and the node coasts (no frames: the estimators see the gap); when messages come
//! back the stream picks up again; a TCP link is reopened every second until it is back.
//! Messages that do not parse (bad CRC frames are skipped by the crate itself), values that
//! are not finite and frames the node could not take in time are counted and logged.

pub mod assemble;
pub mod link;

pub use assemble::{Assembler, Counts, Input};
pub use link::{open, Link, LinkError};
