//! A recording: channels of one Foxglove context whose messages go to an MCAP file (the SDK's
//! writer), to the live server's clients, or both.
//!
//! Why the SDK: its writer and server take the same channels, so a file and a live view show
//! the same messages, and its typed schemas (`foxglove.FrameTransforms`, `foxglove.SceneUpdate`,
//! protobuf with the descriptors in the file) are the ones Foxglove's 3D panel is built on.
//! keyest's own messages stay JSON with a JSON schema: readable by any MCAP reader.
//!
//! A failed file write (disk full) is counted, not repeated: the file is incomplete from
//! there on, the caller's loop goes on, and [`Recording::finish`] says how many were lost.

use crate::live::Live;
use crate::RecordError;
use foxglove::messages::{FrameTransforms, SceneUpdate};
use foxglove::{
    Channel, ChannelDescriptor, Context, McapWriterHandle, PartialMetadata, RawChannel,
};
use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// Where a recording's messages go.
#[derive(Default, Clone, Copy)]
pub struct Sinks<'a> {
    /// An MCAP file (created or replaced).
    pub mcap: Option<&'a Path>,
    /// A live server's clients.
    pub live: Option<&'a Live>,
}

impl<'a> Sinks<'a> {
    pub fn file(path: &'a Path) -> Self {
        Self {
            mcap: Some(path),
            live: None,
        }
    }
}

/// One channel of a recording.
#[derive(Debug, Clone, Copy)]
pub enum ChannelSpec<'a> {
    /// keyest's own message as JSON, with its JSON schema.
    Json {
        topic: &'a str,
        schema_name: &'a str,
        schema: &'a str,
    },
    /// `foxglove.FrameTransforms`: poses of frames (the 3D panel's transform tree).
    FrameTransforms { topic: &'a str },
    /// `foxglove.SceneUpdate`: shapes drawn in frames (the robot's body).
    SceneUpdate { topic: &'a str },
    /// A ROS 2 message: CDR bytes with its `ros2msg` schema (the `.msg` text and those it
    /// refers to), as rosbag2 writes MCAP: what ROS 2 tools and Foxglove decode.
    Ros2 {
        topic: &'a str,
        /// `sensor_msgs/msg/JointState`.
        type_name: &'a str,
        schema: &'a str,
    },
}

impl<'a> ChannelSpec<'a> {
    pub fn json(topic: &'a str, schema_name: &'a str, schema: &'a str) -> Self {
        Self::Json {
            topic,
            schema_name,
            schema,
        }
    }

    fn topic(&self) -> &'a str {
        match *self {
            Self::Json { topic, .. }
            | Self::Ros2 { topic, .. }
            | Self::FrameTransforms { topic }
            | Self::SceneUpdate { topic } => topic,
        }
    }
}

/// Channels and their sinks; dropping it closes the channels (a live client sees them go).
pub struct Recording {
    mcap: Option<(PathBuf, McapWriterHandle<CountedFile>)>,
    write_errors: Arc<WriteErrors>,
    json: BTreeMap<String, Arc<RawChannel>>,
    ros2: BTreeMap<String, Arc<RawChannel>>,
    transforms: BTreeMap<String, Channel<FrameTransforms>>,
    scenes: BTreeMap<String, Channel<SceneUpdate>>,
    /// Channels live as long as their context: a context of its own is kept here.
    _context: Arc<Context>,
    /// Keeps a live server running while its channels do.
    _live: Option<Live>,
}

impl Recording {
    /// Declares `channels` on the live server's context (or a context of their own) and
    /// starts the file. A topic another recording of the same live server holds is refused.
    pub fn create(sinks: Sinks<'_>, channels: &[ChannelSpec<'_>]) -> Result<Self, RecordError> {
        let context = match sinks.live {
            Some(l) => l.context().clone(),
            None => Context::new(),
        };
        let write_errors = Arc::new(WriteErrors::default());
        let mcap = match sinks.mcap {
            Some(path) => {
                let file = File::create(path).map_err(|source| RecordError::Create {
                    path: path.display().to_string(),
                    source,
                })?;
                let topics: BTreeSet<String> =
                    channels.iter().map(|c| c.topic().to_string()).collect();
                // Only ROS 2 channels: rosbag2's profile, so ROS tools take it as theirs.
                let ros2_only = channels
                    .iter()
                    .all(|c| matches!(c, ChannelSpec::Ros2 { .. }));
                let profile = if ros2_only { "ros2" } else { "" };
                let options = foxglove::McapWriteOptions::new().profile(profile);
                let handle = context
                    .mcap_writer_with_options(options)
                    // On a shared live context other roles' channels exist: only ours go here.
                    .channel_filter_fn(move |c: &ChannelDescriptor| topics.contains(c.topic()))
                    .create(CountedFile {
                        inner: BufWriter::new(file),
                        errors: write_errors.clone(),
                    })?;
                Some((path.to_path_buf(), handle))
            }
            None => None,
        };
        let mut rec = Self {
            mcap,
            write_errors,
            json: BTreeMap::new(),
            ros2: BTreeMap::new(),
            transforms: BTreeMap::new(),
            scenes: BTreeMap::new(),
            _context: context.clone(),
            _live: sinks.live.cloned(),
        };
        for spec in channels {
            let builder = context.channel_builder(spec.topic());
            match *spec {
                ChannelSpec::Json {
                    topic,
                    schema_name,
                    schema,
                } => {
                    let ch = builder
                        .message_encoding("json")
                        .schema(foxglove::Schema::new(
                            schema_name,
                            "jsonschema",
                            schema.as_bytes().to_vec(),
                        ))
                        .build_raw()?;
                    rec.json.insert(topic.to_string(), ch);
                }
                ChannelSpec::Ros2 {
                    topic,
                    type_name,
                    schema,
                } => {
                    let ch = builder
                        .message_encoding("cdr")
                        .schema(foxglove::Schema::new(
                            type_name,
                            "ros2msg",
                            schema.as_bytes().to_vec(),
                        ))
                        .build_raw()?;
                    rec.ros2.insert(topic.to_string(), ch);
                }
                ChannelSpec::FrameTransforms { topic } => {
                    rec.transforms.insert(topic.to_string(), builder.build());
                }
                ChannelSpec::SceneUpdate { topic } => {
                    rec.scenes.insert(topic.to_string(), builder.build());
                }
            }
        }
        Ok(rec)
    }

    /// Writes a JSON message on a declared JSON channel at `t_ns` (its log time). With no
    /// sink subscribed (a live view nobody watches) it is not even encoded.
    pub fn write_json(
        &self,
        topic: &str,
        t_ns: u64,
        value: &serde_json::Value,
    ) -> Result<(), RecordError> {
        let ch = declared(&self.json, topic)?;
        if ch.has_sinks() {
            ch.log_with_meta(&serde_json::to_vec(value)?, at(t_ns));
        }
        Ok(())
    }

    /// The same for a message already encoded as JSON (a role that also publishes it).
    pub fn write_json_bytes(&self, topic: &str, t_ns: u64, json: &[u8]) -> Result<(), RecordError> {
        declared(&self.json, topic)?.log_with_meta(json, at(t_ns));
        Ok(())
    }

    /// Writes a CDR-encoded message (with its encapsulation header) on a declared ROS 2
    /// channel at `t_ns`.
    pub fn write_cdr(&self, topic: &str, t_ns: u64, cdr: &[u8]) -> Result<(), RecordError> {
        declared(&self.ros2, topic)?.log_with_meta(cdr, at(t_ns));
        Ok(())
    }

    /// Writes frame poses on a declared `FrameTransforms` channel at `t_ns`.
    pub fn write_transforms(
        &self,
        topic: &str,
        t_ns: u64,
        msg: &FrameTransforms,
    ) -> Result<(), RecordError> {
        declared(&self.transforms, topic)?.log_with_meta(msg, at(t_ns));
        Ok(())
    }

    /// Writes shapes on a declared `SceneUpdate` channel at `t_ns`.
    pub fn write_scene(
        &self,
        topic: &str,
        t_ns: u64,
        msg: &SceneUpdate,
    ) -> Result<(), RecordError> {
        declared(&self.scenes, topic)?.log_with_meta(msg, at(t_ns));
        Ok(())
    }

    /// File writes that failed so far.
    pub fn write_errors(&self) -> u64 {
        self.write_errors.count.load(Ordering::Relaxed)
    }

    /// Writes what is buffered (a reader of a live file sees complete chunks).
    pub fn flush(&self) -> Result<(), RecordError> {
        if let Some((_, h)) = &self.mcap {
            h.flush()?;
        }
        Ok(())
    }

    /// Closes the channels and writes the file's summary; an error if any write was lost.
    pub fn finish(mut self) -> Result<(), RecordError> {
        self.close_channels();
        if let Some((path, h)) = self.mcap.take() {
            let mut file = h.close()?;
            if file.inner.flush().is_err() {
                self.write_errors.note("flush failed".into());
            }
            let failed = self.write_errors();
            if failed > 0 {
                return Err(RecordError::WriteFailed {
                    path: path.display().to_string(),
                    failed,
                    first: self.write_errors.first(),
                });
            }
        }
        Ok(())
    }

    fn close_channels(&mut self) {
        for c in self.json.values().chain(self.ros2.values()) {
            c.close();
        }
        for c in self.transforms.values() {
            c.close();
        }
        for c in self.scenes.values() {
            c.close();
        }
    }
}

impl Drop for Recording {
    fn drop(&mut self) {
        self.close_channels();
    }
}

/// The channel of `topic` among those of one kind.
fn declared<'a, C>(channels: &'a BTreeMap<String, C>, topic: &str) -> Result<&'a C, RecordError> {
    channels
        .get(topic)
        .ok_or_else(|| RecordError::UnknownChannel(topic.to_string()))
}

fn at(t_ns: u64) -> PartialMetadata {
    PartialMetadata {
        log_time: Some(t_ns),
    }
}

#[derive(Default)]
struct WriteErrors {
    count: AtomicU64,
    first: Mutex<Option<String>>,
}

impl WriteErrors {
    fn note(&self, what: String) {
        if self.count.fetch_add(1, Ordering::Relaxed) == 0 {
            *self.first.lock().unwrap_or_else(|p| p.into_inner()) = Some(what);
        }
    }

    fn first(&self) -> String {
        self.first
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
            .unwrap_or_default()
    }
}

/// The file under the SDK's writer. After the first failed write it takes bytes without
/// writing them (the file cannot be whole again) and counts each: the writer's caller neither
/// sees an error per message nor stops.
struct CountedFile {
    inner: BufWriter<File>,
    errors: Arc<WriteErrors>,
}

impl CountedFile {
    fn failed(&self) -> bool {
        self.errors.count.load(Ordering::Relaxed) > 0
    }
}

impl Write for CountedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if !self.failed() {
            if let Err(e) = self.inner.write_all(buf) {
                self.errors.note(e.to_string());
            }
        } else {
            self.errors.count.fetch_add(1, Ordering::Relaxed);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if !self.failed() {
            if let Err(e) = self.inner.flush() {
                self.errors.note(e.to_string());
            }
        }
        Ok(())
    }
}

impl Seek for CountedFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}
