//! ROS 2 bags in MCAP: the layout `ros2 bag record -s mcap` writes (profile `ros2`, schemas
//! in `ros2msg` encoding, messages in `cdr`), so `ros2 bag info`, Foxglove, PlotJuggler and
//! `rosbags` open them. Messages are encoded with [`crate::encode`], the same encoder as the
//! DDS node's.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::RosMessage;

/// Why a bag could not be written.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// Creating the file (or its directory).
    #[error("{path}: {error}")]
    Create {
        path: PathBuf,
        error: std::io::Error,
    },
    /// The MCAP writer.
    #[error("{path}: MCAP: {reason}")]
    Mcap { path: PathBuf, reason: String },
    /// Encoding a message.
    #[error("{path}: topic {topic}: {source}")]
    Encode {
        path: PathBuf,
        topic: String,
        source: crate::CdrError,
    },
    /// A topic written before it was added.
    #[error("{path}: topic {topic} was not added")]
    UnknownTopic { path: PathBuf, topic: String },
}

/// One open bag: add topics, write messages, [`Bag::finish`].
pub struct Bag {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<String, (u16, u32)>,
}

impl Bag {
    /// Creates `path` (truncating it; its directory too if missing).
    pub fn create(path: &Path) -> Result<Bag, BagError> {
        let err = |error| BagError::Create {
            path: path.to_owned(),
            error,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(err)?;
        }
        let f = File::create(path).map_err(err)?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(Some(mcap::Compression::Zstd))
            .create(BufWriter::new(f))
            .map_err(|e| BagError::Mcap {
                path: path.to_owned(),
                reason: e.to_string(),
            })?;
        Ok(Bag {
            path: path.to_owned(),
            writer,
            channels: BTreeMap::new(),
        })
    }

    fn mcap_err(&self, e: mcap::McapError) -> BagError {
        BagError::Mcap {
            path: self.path.clone(),
            reason: e.to_string(),
        }
    }

    /// Adds topic `topic` (absolute, `/joint_states`) of type `M`; adding it again is a no-op.
    pub fn add_topic<M: RosMessage>(&mut self, topic: &str) -> Result<(), BagError> {
        if self.channels.contains_key(topic) {
            return Ok(());
        }
        let schema = self
            .writer
            .add_schema(M::ROS_NAME, "ros2msg", M::schema().as_bytes())
            .map_err(|e| self.mcap_err(e))?;
        let mut meta = BTreeMap::new();
        meta.insert("offered_qos_profiles".to_string(), String::new());
        let ch = self
            .writer
            .add_channel(schema, topic, "cdr", &meta)
            .map_err(|e| self.mcap_err(e))?;
        self.channels.insert(topic.to_string(), (ch, 0));
        Ok(())
    }

    /// Writes `msg` on `topic` at `time_ns` (log and publish time, ns since the epoch).
    pub fn write<M: RosMessage + Serialize>(
        &mut self,
        topic: &str,
        msg: &M,
        time_ns: u64,
    ) -> Result<(), BagError> {
        let bytes = crate::encode(msg).map_err(|source| BagError::Encode {
            path: self.path.clone(),
            topic: topic.to_string(),
            source,
        })?;
        let Some((ch, seq)) = self.channels.get_mut(topic) else {
            return Err(BagError::UnknownTopic {
                path: self.path.clone(),
                topic: topic.to_string(),
            });
        };
        *seq = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: *ch,
            sequence: *seq,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.writer
            .write_to_known_channel(&header, &bytes)
            .map_err(|e| BagError::Mcap {
                path: self.path.clone(),
                reason: e.to_string(),
            })
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<(), BagError> {
        self.writer.finish().map_err(|e| self.mcap_err(e))?;
        Ok(())
    }
}
