//! The JSON-lines log format every process writes to `<run>/logs/<name>.jsonl`.
//!
//! One line per event and one line per closed span, each a JSON object:
//!
//! ```json
//! {"kind":"event","wall_us":1736000000123456,"sim_s":12.5,"node":18,"role":"module",
//!  "name":"module-0x12","level":"INFO","target":"module_actor::process",
//!  "message":"peer joined","fields":{"peer":21},"span":"step"}
//! {"kind":"span","wall_us":1736000000123000,"dur_us":42,"sim_s":12.5,"node":18,...,
//!  "message":"step","fields":{"inputs":1,"outputs":0}}
//! ```
//!
//! `wall_us` is Unix microseconds (CLOCK_REALTIME, shared by every process of the machine), so
//! lines of different processes merge into one timeline; `sim_s` is the run's sim time (null
//! before the launcher's power-on clock arrives). A span line is written when the span closes
//! and carries its start in `wall_us`/`sim_s` and its length in `dur_us`. `ckbot logs` merges
//! these files and `ckbot trace` turns them into a Chrome trace.
//!
//! The file is written through a [`LineAppender`]: a full disk costs log lines (counted, see
//! [`LogFile::unwritten`]), never the process and never half a line. When writing works again
//! the first line after the gap is followed by a `WARN` line saying how many were lost and why.

use std::sync::{Arc, Mutex, OnceLock};

use crate::appender::{LineAppender, Outcome, Unwritten};

use serde_json::{Map, Value};
use tracing::field::{Field, Visit};
use tracing::span::{Attributes, Id, Record};
use tracing::{Event, Subscriber};
use tracing_subscriber::layer::Context as LayerContext;
use tracing_subscriber::registry::LookupSpan;

/// Reads the run's sim time now, in seconds (0 before sim zero).
pub type SimSeconds = Box<dyn Fn() -> f64 + Send + Sync>;

static CLOCK: OnceLock<SimSeconds> = OnceLock::new();

/// Gives the log layer the run's clock, so lines carry sim time from now on. The clock is a
/// function because reading it needs the machine's monotonic clock, which is the process
/// shell's (this format stays free of any I/O but the log file it writes).
pub fn set_clock(sim_seconds: SimSeconds) {
    let _ = CLOCK.set(sim_seconds);
}

/// Unix microseconds now.
pub fn wall_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

fn sim_s() -> Value {
    match CLOCK.get() {
        Some(sim_seconds) => Value::from(sim_seconds()),
        None => Value::Null,
    }
}

/// Node id from a process name `module-0x12` or `module-can1-0x12` (other roles have none).
pub fn node_of_name(name: &str) -> Option<u8> {
    name.parse::<crate::names::ProcessName>()
        .ok()
        .and_then(|p| p.module_addr())
        .map(|a| a.node)
}

struct Fields<'a>(&'a mut Map<String, Value>, Option<&'a mut String>);

impl Visit for Fields<'_> {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        let text = format!("{value:?}");
        if field.name() == "message"
            && let Some(m) = self.1.as_deref_mut()
        {
            *m = text;
            return;
        }
        self.0.insert(field.name().to_string(), Value::from(text));
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message"
            && let Some(m) = self.1.as_deref_mut()
        {
            *m = value.to_string();
            return;
        }
        self.0.insert(field.name().to_string(), Value::from(value));
    }
    fn record_i64(&mut self, field: &Field, value: i64) {
        self.0.insert(field.name().to_string(), Value::from(value));
    }
    fn record_u64(&mut self, field: &Field, value: u64) {
        self.0.insert(field.name().to_string(), Value::from(value));
    }
    fn record_f64(&mut self, field: &Field, value: f64) {
        self.0.insert(field.name().to_string(), Value::from(value));
    }
    fn record_bool(&mut self, field: &Field, value: bool) {
        self.0.insert(field.name().to_string(), Value::from(value));
    }
}

/// What a span keeps until it closes.
struct SpanData {
    wall_us: u64,
    opened: std::time::Instant,
    sim_s: Value,
    fields: Map<String, Value>,
}

/// The log file a [`JsonLines`] layer writes, shared so the process shell can report what it
/// lost after the layer went into the subscriber.
#[derive(Clone, Debug)]
pub struct LogFile(Arc<Mutex<LineAppender>>);

impl LogFile {
    /// What the log is missing (a full disk), if anything.
    pub fn unwritten(&self) -> Option<Unwritten> {
        self.0.lock().ok().and_then(|a| a.unwritten())
    }
}

/// The layer: writes each event and each closed span as one JSON line.
pub struct JsonLines {
    out: LogFile,
    role: String,
    name: String,
    node: Option<u8>,
}

impl JsonLines {
    pub fn new(out: LineAppender, role: &str, name: &str) -> Self {
        JsonLines {
            out: LogFile(Arc::new(Mutex::new(out))),
            role: role.to_string(),
            name: name.to_string(),
            node: node_of_name(name),
        }
    }

    /// The file this layer writes.
    pub fn file(&self) -> LogFile {
        self.out.clone()
    }

    fn text(&self, mut obj: Map<String, Value>) -> String {
        obj.insert(
            "node".into(),
            self.node.map(Value::from).unwrap_or(Value::Null),
        );
        obj.insert("role".into(), Value::from(self.role.as_str()));
        obj.insert("name".into(), Value::from(self.name.as_str()));
        let mut text = Value::Object(obj).to_string();
        text.push('\n');
        text
    }

    fn line(&self, obj: Map<String, Value>) {
        let text = self.text(obj);
        let Ok(mut out) = self.out.0.lock() else {
            return;
        };
        // One write per line: lines of a live run are complete when `logs -f` reads them.
        if let Outcome::Resumed { lost, error } = out.append(text.as_bytes(), 1) {
            // The gap, said in the log itself, where a reader of the log looks.
            let mut obj = Map::new();
            obj.insert("kind".into(), Value::from("event"));
            obj.insert("wall_us".into(), Value::from(wall_us()));
            obj.insert("sim_s".into(), sim_s());
            obj.insert("level".into(), Value::from("WARN"));
            obj.insert("target".into(), Value::from(module_path!()));
            obj.insert("message".into(), Value::from("log lines lost"));
            let mut fields = Map::new();
            fields.insert("lost".into(), Value::from(lost));
            fields.insert("error".into(), Value::from(error));
            obj.insert("fields".into(), Value::Object(fields));
            let notice = self.text(obj);
            out.append(notice.as_bytes(), 1);
        }
    }
}

impl<S> tracing_subscriber::Layer<S> for JsonLines
where
    S: Subscriber + for<'a> LookupSpan<'a>,
{
    fn on_new_span(&self, attrs: &Attributes<'_>, id: &Id, ctx: LayerContext<'_, S>) {
        let mut fields = Map::new();
        attrs.record(&mut Fields(&mut fields, None));
        if let Some(span) = ctx.span(id) {
            span.extensions_mut().insert(SpanData {
                wall_us: wall_us(),
                opened: std::time::Instant::now(),
                sim_s: sim_s(),
                fields,
            });
        }
    }

    fn on_record(&self, id: &Id, values: &Record<'_>, ctx: LayerContext<'_, S>) {
        if let Some(span) = ctx.span(id)
            && let Some(data) = span.extensions_mut().get_mut::<SpanData>()
        {
            values.record(&mut Fields(&mut data.fields, None));
        }
    }

    fn on_event(&self, event: &Event<'_>, ctx: LayerContext<'_, S>) {
        let mut fields = Map::new();
        let mut message = String::new();
        event.record(&mut Fields(&mut fields, Some(&mut message)));
        let meta = event.metadata();
        let mut obj = Map::new();
        obj.insert("kind".into(), Value::from("event"));
        obj.insert("wall_us".into(), Value::from(wall_us()));
        obj.insert("sim_s".into(), sim_s());
        obj.insert("level".into(), Value::from(meta.level().as_str()));
        obj.insert("target".into(), Value::from(meta.target()));
        obj.insert("message".into(), Value::from(message));
        obj.insert("fields".into(), Value::Object(fields));
        if let Some(span) = ctx.event_span(event) {
            obj.insert("span".into(), Value::from(span.name()));
        }
        self.line(obj);
    }

    fn on_close(&self, id: Id, ctx: LayerContext<'_, S>) {
        let Some(span) = ctx.span(&id) else { return };
        let mut ext = span.extensions_mut();
        let Some(data) = ext.remove::<SpanData>() else {
            return;
        };
        let meta = span.metadata();
        let mut obj = Map::new();
        obj.insert("kind".into(), Value::from("span"));
        obj.insert("wall_us".into(), Value::from(data.wall_us));
        obj.insert(
            "dur_us".into(),
            Value::from(data.opened.elapsed().as_micros() as u64),
        );
        obj.insert("sim_s".into(), data.sim_s);
        obj.insert("level".into(), Value::from(meta.level().as_str()));
        obj.insert("target".into(), Value::from(meta.target()));
        obj.insert("message".into(), Value::from(meta.name()));
        obj.insert("fields".into(), Value::Object(data.fields));
        self.line(obj);
    }
}

/// The filter of a process: `RUST_LOG` if set (the launcher passes `--log-level` down that
/// way), else `info`. A bare level keeps iceoryx2's own chatter at `warn`.
pub fn filter_from_env() -> tracing_subscriber::EnvFilter {
    let spec = std::env::var("RUST_LOG").unwrap_or_default();
    let spec = spec.trim();
    let spec = if spec.is_empty() {
        "info".to_string()
    } else {
        spec.to_string()
    };
    let spec = if spec.contains('=') || spec.contains(',') {
        spec
    } else {
        format!("{spec},iceoryx2=warn,iceoryx2_bb_posix=warn,iceoryx2_cal=warn")
    };
    tracing_subscriber::EnvFilter::try_new(&spec)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_ids_come_from_module_names() {
        assert_eq!(node_of_name("module-0x12"), Some(0x12));
        assert_eq!(node_of_name("module-ff"), Some(0xff));
        assert_eq!(node_of_name("wire-can0"), None);
        assert_eq!(node_of_name("world"), None);
    }

    #[test]
    fn events_and_spans_become_json_lines() {
        use tracing_subscriber::layer::SubscriberExt;
        let dir = std::env::temp_dir().join(format!("ckbot-logfmt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("module-0x15.jsonl");
        let _ = std::fs::remove_file(&path);
        let file = LineAppender::open(&path, crate::appender::Unit::LogLines);
        let sub =
            tracing_subscriber::registry().with(JsonLines::new(file, "module", "module-0x15"));
        tracing::subscriber::with_default(sub, || {
            let span = tracing::info_span!("step", outputs = tracing::field::Empty);
            let _g = span.enter();
            tracing::info!(peer = 0x12u8, why = "test", "peer joined");
            span.record("outputs", 3u64);
        });
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        let ev = &lines[0];
        assert_eq!(ev["kind"], "event");
        assert_eq!(ev["message"], "peer joined");
        assert_eq!(ev["fields"]["peer"], 0x12);
        assert_eq!(ev["fields"]["why"], "test");
        assert_eq!(ev["node"], 0x15);
        assert_eq!(ev["role"], "module");
        assert_eq!(ev["level"], "INFO");
        assert_eq!(ev["span"], "step");
        assert!(ev["sim_s"].is_null(), "no clock yet");
        assert!(ev["wall_us"].as_u64().unwrap() > 1_600_000_000_000_000);
        let sp = &lines[1];
        assert_eq!(sp["kind"], "span");
        assert_eq!(sp["message"], "step");
        assert_eq!(sp["fields"]["outputs"], 3);
        assert!(sp["dur_us"].is_u64());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_log_on_a_full_disk_counts_its_lines_and_the_process_carries_on() {
        use tracing_subscriber::layer::SubscriberExt;
        let layer = JsonLines::new(
            LineAppender::open("/dev/full", crate::appender::Unit::LogLines),
            "wire",
            "wire-can0",
        );
        let file = layer.file();
        let sub = tracing_subscriber::registry().with(layer);
        tracing::subscriber::with_default(sub, || {
            for i in 0..5 {
                tracing::warn!(i, "a line the disk has no room for");
            }
        });
        let u = file.unwritten().expect("the loss is reported");
        assert_eq!(u.lost, 5);
        assert_eq!(u.path, "/dev/full");
        assert!(!u.writing);
    }

    #[test]
    fn when_writing_works_again_the_log_says_how_many_lines_it_lost() {
        use tracing_subscriber::layer::SubscriberExt;
        let dir = std::env::temp_dir().join(format!("ckbot-logfmt-gap-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // A plain file where the logs folder should be: no log file can be created yet.
        let blocker = dir.join("logs");
        std::fs::write(&blocker, b"").unwrap();
        let path = blocker.join("world.jsonl");
        let appender = LineAppender::open(&path, crate::appender::Unit::LogLines)
            .with_retry(std::time::Duration::ZERO);
        let layer = JsonLines::new(appender, "world", "world");
        let file = layer.file();
        let sub = tracing_subscriber::registry().with(layer);
        tracing::subscriber::with_default(sub, || {
            for i in 0..3 {
                tracing::info!(i, "lost");
            }
            std::fs::remove_file(&blocker).unwrap();
            tracing::info!("kept");
        });
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2, "{text}");
        assert_eq!(lines[0]["message"], "kept");
        assert_eq!(lines[1]["message"], "log lines lost");
        assert_eq!(lines[1]["level"], "WARN");
        assert_eq!(lines[1]["fields"]["lost"], 3);
        let u = file.unwritten().unwrap();
        assert_eq!((u.lost, u.writing), (3, true));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
