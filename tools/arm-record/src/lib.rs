//! `arm-record` as a library: the recording's messages and schemas ([`messages`]), the events
//! derived from the samples ([`events`]), the MCAP writer ([`writer`]) and the sleep between
//! drains ([`pace`]). The process
//! (`main.rs`) subscribes to every sample service of the loop's topology and feeds this; tests read a
//! recording back without any IPC.

pub mod events;
pub mod messages;
pub mod pace;
pub mod writer;

pub use writer::{
    channels_of, ChannelCounts, RecordCounts, RecordError, Recorder, SampleChannel, COMMAND_TOPIC,
    ESTIMATE_TOPIC, EVENT_TOPIC, SENSOR_TOPIC,
};

/// Name of the counts file written next to the recording.
pub const COUNTS_FILE: &str = "record.json";
