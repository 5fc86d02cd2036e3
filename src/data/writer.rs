//! Writing recordings: complete episodes only, into a temporary file next to the target
//! ([`crate::files::Pending`]), renamed into place when finished.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use serde::Serialize;
use serde_json::Value;

use super::messages::{
    schemas, EpisodeMessage, StateMessage, StepMessage, INFO_KEY, METADATA_NAME,
};
use super::scene::{
    scene_schema, tf_schema, Scene, SCENE_SCHEMA, SCENE_TOPIC, TF_SCHEMA, TF_TOPIC,
};
use super::{Episode, RecordingInfo, StateSizes};
use crate::error::{Error, Result};
use crate::files::Pending;

/// A channel of the file being written.
#[derive(Default)]
struct Topic {
    id: u16,
    /// Messages written so far (the next message's sequence number).
    sequence: u32,
}

impl Topic {
    /// Writes one message on this topic.
    fn write(
        &mut self,
        mcap: &mut mcap::Writer<BufWriter<File>>,
        path: &Path,
        log_time: u64,
        message: &impl Serialize,
    ) -> Result<()> {
        let data = serde_json::to_vec(message)
            .map_err(|e| Error::Invalid(format!("a message does not serialise: {e}")))?;
        let header = MessageHeader {
            channel_id: self.id,
            sequence: self.sequence,
            log_time,
            publish_time: log_time,
        };
        self.sequence = self.sequence.wrapping_add(1);
        mcap.write_to_known_channel(&header, &data)
            .map_err(|e| mcap_error(path, e))
    }
}

/// Writes a recording, one complete episode at a time.
///
/// The file is written under a temporary name next to `path` and renamed to `path` by
/// [`Recorder::finish`]. A recorder dropped without `finish` (an error, a panic) finishes the
/// file itself if it holds at least one complete episode, so no completed episode is lost;
/// otherwise it removes the partial file.
pub struct Recorder {
    path: PathBuf,
    /// The file being written, under its temporary name.
    file: Pending,
    info: RecordingInfo,
    mcap: mcap::Writer<BufWriter<File>>,
    step: Topic,
    state: Topic,
    episode: Topic,
    /// The `/scene` and `/tf` topics, when the info asks for a scene.
    scene: Option<[Topic; 2]>,
    /// Episodes written.
    episodes: usize,
    /// Log time at which the next episode starts, ns.
    start_ns: u64,
    /// One step's simulated time, ns.
    dt_ns: u64,
    /// State sizes of the episodes written.
    state_sizes: Option<StateSizes>,
    /// An episode's messages are partly written (a write failed): the file is unusable.
    mid_episode: bool,
    /// The file was finished (or abandoned) already.
    closed: bool,
}

impl Recorder {
    /// Starts a recording at `path`, refusing an existing file unless `force`.
    pub fn create(path: impl AsRef<Path>, info: RecordingInfo, force: bool) -> Result<Recorder> {
        let path = path.as_ref().to_path_buf();
        info.check()
            .map_err(|problem| Error::file(&path, format!("cannot record: {problem}")))?;
        crate::files::check_output(&path, force)?;
        let pending = Pending::new(&path)?;
        let partial = pending.path();
        let file = File::create(partial).map_err(|e| Error::io(&path, e))?;
        // Dropped on an error, `pending` removes the file.
        let mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .create(BufWriter::new(file))
            .map_err(|e| mcap_error(&path, e))?;
        // At least 1 ns, so that log times increase even with sub-nanosecond steps.
        let dt_ns = ((info.dt * 1e9).round() as u64).max(1);
        // From here on, an error drops the recorder, which removes the partial file.
        let mut recorder = Recorder {
            path,
            file: pending,
            info,
            mcap,
            step: Topic::default(),
            state: Topic::default(),
            episode: Topic::default(),
            scene: None,
            episodes: 0,
            start_ns: 0,
            dt_ns,
            state_sizes: None,
            mid_episode: false,
            closed: false,
        };
        recorder.write_header()?;
        Ok(recorder)
    }

    /// Writes the metadata record and declares the topics with their schemas.
    fn write_header(&mut self) -> Result<()> {
        let info_json = serde_json::to_string(&self.info)
            .map_err(|e| Error::Invalid(format!("the recording info does not serialise: {e}")))?;
        let metadata = BTreeMap::from([
            (INFO_KEY.to_string(), info_json),
            (
                "format_version".into(),
                self.info.format_version.to_string(),
            ),
            ("env".into(), self.info.env.to_string()),
            ("expert".into(), self.info.expert.clone()),
            ("seed".into(), self.info.seed.to_string()),
            ("tool_version".into(), self.info.tool_version.clone()),
        ]);
        self.mcap
            .write_metadata(&Metadata {
                name: METADATA_NAME.into(),
                metadata,
            })
            .map_err(|e| mcap_error(&self.path, e))?;
        let mut ids = [0; 3];
        for (id, (topic, name, schema)) in ids.iter_mut().zip(schemas(&self.info)) {
            *id = self.add_topic(topic, name, &schema)?;
        }
        [self.step.id, self.state.id, self.episode.id] = ids;
        if self.info.scene {
            let scene = self.add_topic(SCENE_TOPIC, SCENE_SCHEMA, &scene_schema())?;
            let tf = self.add_topic(TF_TOPIC, TF_SCHEMA, &tf_schema())?;
            self.scene = Some([scene, tf].map(|id| Topic { id, sequence: 0 }));
        }
        Ok(())
    }

    /// Declares a topic of JSON messages with its JSON Schema; returns its channel id.
    fn add_topic(&mut self, topic: &str, schema_name: &str, schema: &Value) -> Result<u16> {
        let schema_id = self
            .mcap
            .add_schema(schema_name, "jsonschema", schema.to_string().as_bytes())
            .map_err(|e| mcap_error(&self.path, e))?;
        self.mcap
            .add_channel(schema_id, topic, "json", &BTreeMap::new())
            .map_err(|e| mcap_error(&self.path, e))
    }

    /// The configuration being recorded.
    pub fn info(&self) -> &RecordingInfo {
        &self.info
    }

    /// The file this recorder finishes into.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The log time in seconds at which the next episode's first step goes (log times
    /// are simulated time, cumulative across episodes).
    pub fn next_start_s(&self) -> f64 {
        self.start_ns as f64 * 1e-9
    }

    /// Episodes written so far; the next episode's index.
    pub fn episodes(&self) -> usize {
        self.episodes
    }

    /// Checks a complete episode (its index must be [`Recorder::episodes`]; every number
    /// finite; sizes as in the info; a state for every step) and writes it: its `/state` and
    /// `/step` messages, then its `/episode` record, then ends the chunk.
    pub fn write_episode(&mut self, episode: &Episode) -> Result<()> {
        self.write_episode_scene(episode, &[])
    }

    /// [`Recorder::write_episode`] with the episode's `/scene` and `/tf` messages, one
    /// [`Scene`] per step, required when the info asks for a scene.
    pub fn write_episode_scene(&mut self, episode: &Episode, scenes: &[Scene]) -> Result<()> {
        let refuse = |problem: String| {
            Error::file(
                &self.path,
                format!("refusing to write episode {}: {problem}", episode.index),
            )
        };
        if self.mid_episode {
            return Err(refuse(
                "an earlier write failed, so the recording cannot continue".into(),
            ));
        }
        if episode.index != self.episodes {
            return Err(refuse(format!(
                "the next episode of the recording is {}",
                self.episodes
            )));
        }
        let sizes = episode
            .check(&self.info, self.state_sizes)
            .map_err(refuse)?;
        let scene_len = if self.info.scene {
            episode.steps.len()
        } else {
            0
        };
        if scenes.len() != scene_len {
            return Err(refuse(format!(
                "{} scene messages for {scene_len} expected",
                scenes.len()
            )));
        }
        self.mid_episode = true;
        // Log times only order the messages: saturating is fine.
        let (start, dt) = (self.start_ns, self.dt_ns);
        let log_time = |t: usize| start.saturating_add((t as u64).saturating_mul(dt));
        let (mcap, path) = (&mut self.mcap, &self.path);
        for step in &episode.steps {
            let time = log_time(step.t);
            // `check` made sure every step has its state.
            if let Some(state) = &step.state {
                let message = StateMessage::new(episode.index, step.t, state);
                self.state.write(mcap, path, time, &message)?;
            }
            let message = StepMessage::new(episode.index, step);
            self.step.write(mcap, path, time, &message)?;
            if let (Some([scene_topic, tf_topic]), Some(scene)) =
                (self.scene.as_mut(), scenes.get(step.t))
            {
                scene_topic.write(mcap, path, time, &scene.update)?;
                tf_topic.write(mcap, path, time, &scene.transforms)?;
            }
        }
        // The /episode record shares its last step's log time, so every message of episode
        // k comes before those of episode k + 1, which starts where k ended.
        let last = log_time(episode.steps.len() - 1);
        let message = EpisodeMessage::new(episode);
        self.episode.write(mcap, path, last, &message)?;
        self.mcap.flush().map_err(|e| mcap_error(&self.path, e))?;
        self.mid_episode = false;
        self.episodes += 1;
        self.start_ns = log_time(episode.steps.len());
        self.state_sizes = Some(sizes);
        Ok(())
    }

    /// Finishes the file (summary, footer), flushes it and renames it into place; returns
    /// its path. A recording without a complete episode is not kept: that is an error.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.close()
    }

    fn close(&mut self) -> Result<PathBuf> {
        self.closed = true;
        // The mcap writer's `finish` writes the summary and footer and flushes the file (which
        // closes when the recorder drops).
        let finished = self.mcap.finish().map_err(|e| mcap_error(&self.path, e));
        let problem = if self.mid_episode {
            Some("a write failed in the middle of an episode, so nothing was kept")
        } else if self.episodes == 0 {
            Some("no episode was completed, so nothing was written")
        } else {
            None
        };
        // Otherwise the partial file, holding nothing usable, is removed with `self.file`.
        finished?;
        if let Some(problem) = problem {
            return Err(Error::file(&self.path, problem));
        }
        self.file.commit()?;
        Ok(self.path.clone())
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if !self.closed {
            // Keeps the completed episodes; there is no one to report an error to.
            let _ = self.close();
        }
    }
}

/// An error writing the recording `path` (the target, not its temporary file): an I/O
/// error as itself ("No space left on device"), anything else as the MCAP writer says.
fn mcap_error(path: &Path, e: mcap::McapError) -> Error {
    match e {
        mcap::McapError::Io(e) => Error::io(path, e),
        e => Error::file(path, format!("cannot write MCAP: {e}")),
    }
}
