//! `ckbot view [--run-dir DIR] [--port P]`: a live web page of a run, served on 127.0.0.1.
//!
//! The page shows the floor (the robot's pose and path, each module with its vote, decision,
//! gait step and life: alive, paused, dead or restarted; the boards, the jammer, the IR links
//! lit while bytes pass, the self-reassembly clusters, docks and camera sightings where the
//! run has them), the buses (frames per second per message class per segment, error frames)
//! and the event stream. On a finished run a time slider replays it from the run folder.
//!
//! This is the thin shell: [`model::Model`] turns the run folder into page state (pure, unit
//! tested); here a poller thread calls [`model::Model::poll`] every `--poll-ms` and wakes
//! the page streams when something changed. The server is `tiny_http`, blocking, one thread
//! per request:
//!
//! * `GET /`: the page, static HTML/JS/SVG embedded in the binary (`page.html`); `/?still`
//!   draws the run as it stands and does not follow it (for screenshots: a headless browser
//!   draws once the network is quiet, which a followed live run never is); `/?t=S` opens a
//!   finished run at sim second `S`;
//! * `GET /state[?cursor=C]`: one update as JSON (everything, or what came after cursor `C`);
//! * `GET /events[?cursor=C]`: the same updates as server-sent events (`event: update`, the
//!   cursor as the event id, so a reconnecting page, which sends `Last-Event-ID`, gets only
//!   what it missed). A stream of a live run ends after [`STREAM_SPAN`] and the page
//!   reconnects [`RETRY_MS`] later with its cursor, losing nothing; a stream of a finished run
//!   ends after its one update (the page then closes it).
//!
//! `--port 0` picks a free port; the first line on stdout is always
//! `ckbot view: serving http://127.0.0.1:PORT/`.

pub mod model;

use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;

use model::{Cursor, Model};

#[derive(Args, Debug, Clone)]
pub struct ViewArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Port on 127.0.0.1 (0: any free one; the URL is the first line on stdout).
    #[arg(long, default_value_t = 8620)]
    pub port: u16,
    /// How often the run folder is read, in milliseconds.
    #[arg(long, default_value_t = 250)]
    pub poll_ms: u64,
}

/// The page: HTML, CSS, JS and SVG in one file, no build step.
pub const PAGE: &str = include_str!("page.html");

/// How long one event stream of a live run lasts. Why it ends at all: a page that went away
/// without a word (a closed laptop) holds its thread only this long, and a headless browser,
/// whose virtual time stands still while a fetch is open, gets on with the page (the end to
/// end test's `--virtual-time-budget`).
pub const STREAM_SPAN: Duration = Duration::from_secs(2);

/// How long the page waits before it reconnects a stream that ended (the SSE `retry:`).
pub const RETRY_MS: u64 = 500;

/// What the page asked for.
#[derive(Debug, PartialEq, Eq)]
pub enum Route {
    Page,
    State {
        cursor: Option<String>,
    },
    Events {
        cursor: Option<String>,
    },
    NotFound,
    /// Not a GET (or HEAD).
    Method,
}

/// Sorts a request by its method and URL (pure: unit tested).
pub fn route(method: &str, url: &str) -> Route {
    if !matches!(method, "GET" | "HEAD") {
        return Route::Method;
    }
    let (path, query) = url.split_once('?').unwrap_or((url, ""));
    let cursor = query
        .split('&')
        .find_map(|kv| kv.strip_prefix("cursor="))
        .filter(|c| !c.is_empty())
        .map(str::to_string);
    match path {
        "/" | "/index.html" => Route::Page,
        "/state" => Route::State { cursor },
        "/events" => Route::Events { cursor },
        _ => Route::NotFound,
    }
}

/// One server-sent event: `id`, `event: update`, the JSON on one `data:` line (JSON from
/// `serde_json::to_string` has no raw newline).
pub fn sse_frame(id: &str, json: &str) -> String {
    format!("id: {id}\nevent: update\ndata: {json}\n\n")
}

/// The model and the bell the poller rings when it changed.
struct Shared {
    model: Mutex<Model>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, Model> {
        // A handler that panicked mid-read leaves a model that is still whole (every write
        // is done by the poller between whole polls).
        self.model.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The update after `cursor` (a cursor of ours, else everything).
    fn update_json(&self, cursor: Option<&str>) -> anyhow::Result<Json> {
        let m = self.lock();
        let from = cursor.and_then(|c| m.parse_cursor(c));
        let u = m.update(from);
        let json = serde_json::to_string(&u).context("serialising the page state")?;
        Ok(Json {
            id: u.cursor.clone(),
            at: m.cursor(),
            live: m.is_live(),
            json,
        })
    }
}

/// One update, serialised.
struct Json {
    /// The cursor after it, as the page gets it (the SSE id).
    id: String,
    at: Cursor,
    /// The run still runs (else nothing will come after this).
    live: bool,
    json: String,
}

pub fn run(args: &ViewArgs) -> anyhow::Result<i32> {
    let dir = match super::run_dir(&args.run_dir, "view") {
        Ok(d) => d,
        Err(e) => return super::bad_input(e),
    };
    let token = format!(
        "{:x}{:x}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos())
    );
    if !dir.processes_path().exists() {
        // Served all the same: a launcher may be starting there (the page fills in when it
        // writes its table); but a mistyped folder should not look like an empty run.
        eprintln!(
            "ckbot view: {} has no processes.json (yet): not a run folder, or its launcher \
             has not started its children",
            dir.path().display()
        );
    }
    let mut model = Model::new(&dir, &token);
    model.poll();
    for f in &model.now.skipped.files {
        eprintln!("ckbot view: skipped (does not parse): {f}");
    }
    let server = match tiny_http::Server::http(("127.0.0.1", args.port)) {
        Ok(s) => s,
        Err(e) => {
            return super::bad_input(format!(
                "ckbot view: cannot listen on 127.0.0.1:{}: {e}",
                args.port
            ));
        }
    };
    let port = server
        .server_addr()
        .to_ip()
        .map(|a| a.port())
        .context("the server has no IP address")?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "ckbot view: serving http://127.0.0.1:{port}/")?;
        out.flush()?;
    }
    eprintln!(
        "ckbot view: run {} ({}); Ctrl-C stops",
        dir.path().display(),
        if model.is_live() { "live" } else { "finished" }
    );
    let shared = Arc::new(Shared {
        model: Mutex::new(model),
        changed: Condvar::new(),
    });
    {
        let shared = Arc::clone(&shared);
        let period = Duration::from_millis(args.poll_ms.max(20));
        std::thread::Builder::new()
            .name("view-poll".into())
            .spawn(move || {
                loop {
                    std::thread::sleep(period);
                    let changed = shared.lock().poll();
                    if changed {
                        shared.changed.notify_all();
                    }
                }
            })
            .context("starting the poller")?;
    }
    for request in server.incoming_requests() {
        let shared = Arc::clone(&shared);
        // A thread per request: an event stream holds its thread for as long as the page
        // is open; a thread that cannot start drops its request (the page retries).
        let _ = std::thread::Builder::new()
            .name("view-http".into())
            .spawn(move || {
                if let Err(e) = handle(request, &shared) {
                    // A page that closed its stream: nothing to tell anyone.
                    if !is_disconnect(&e) {
                        eprintln!("ckbot view: {e:#}");
                    }
                }
            });
    }
    Ok(0)
}

fn is_disconnect(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>().is_some_and(|io| {
            matches!(
                io.kind(),
                std::io::ErrorKind::BrokenPipe
                    | std::io::ErrorKind::ConnectionReset
                    | std::io::ErrorKind::ConnectionAborted
            )
        })
    })
}

fn header(name: &str, value: &str) -> tiny_http::Header {
    tiny_http::Header::from_bytes(name.as_bytes(), value.as_bytes())
        .unwrap_or_else(|()| unreachable!("static header {name}: {value}"))
}

fn handle(request: tiny_http::Request, shared: &Shared) -> anyhow::Result<()> {
    use tiny_http::Response;
    let r = route(request.method().as_str(), request.url());
    match r {
        Route::Page => request.respond(
            Response::from_string(PAGE)
                .with_header(header("Content-Type", "text/html; charset=utf-8"))
                .with_header(header("Cache-Control", "no-cache")),
        )?,
        Route::State { cursor } => {
            let u = shared.update_json(cursor.as_deref())?;
            request.respond(
                Response::from_string(u.json)
                    .with_header(header("Content-Type", "application/json"))
                    .with_header(header("Cache-Control", "no-store")),
            )?
        }
        Route::Events { cursor } => {
            // A reconnecting EventSource sends the last id it saw: that wins over the URL's.
            let last = request
                .headers()
                .iter()
                .find(|h| h.field.equiv("Last-Event-ID"))
                .map(|h| h.value.as_str().to_string())
                .or(cursor);
            stream(request, shared, last)?
        }
        Route::NotFound => {
            request.respond(Response::from_string("not found\n").with_status_code(404))?
        }
        Route::Method => request.respond(
            Response::from_string("only GET\n")
                .with_status_code(405)
                .with_header(header("Allow", "GET, HEAD")),
        )?,
    }
    Ok(())
}

/// An event stream: an update now, then one whenever the model changes, for
/// [`STREAM_SPAN`] (a live run) or just the one (a finished run).
///
/// The body is chunked (HTTP/1.1), one chunk a frame: the stream has an end the browser
/// sees while the connection stays open for its reconnect. An HTTP/1.0 client, which knows
/// no chunks, gets the one update as a whole response.
fn stream(
    request: tiny_http::Request,
    shared: &Shared,
    last: Option<String>,
) -> anyhow::Result<()> {
    let http11 = *request.http_version() >= tiny_http::HTTPVersion(1, 1);
    if !http11 {
        let u = shared.update_json(last.as_deref())?;
        let body = format!("retry: {RETRY_MS}\n\n{}", sse_frame(&u.id, &u.json));
        request.respond(
            tiny_http::Response::from_string(body)
                .with_header(header("Content-Type", "text/event-stream"))
                .with_header(header("Cache-Control", "no-store")),
        )?;
        return Ok(());
    }
    let deadline = Instant::now() + STREAM_SPAN;
    let mut w = request.into_writer();
    w.write_all(
        b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\n\
          Transfer-Encoding: chunked\r\n\r\n",
    )?;
    write_chunk(&mut w, format!("retry: {RETRY_MS}\n\n").as_bytes())?;
    let mut cursor = last;
    let mut sent: Option<Cursor> = None;
    loop {
        let u = shared.update_json(cursor.as_deref())?;
        if sent != Some(u.at) {
            write_chunk(&mut w, sse_frame(&u.id, &u.json).as_bytes())?;
            sent = Some(u.at);
            cursor = Some(u.id);
        }
        let left = deadline.saturating_duration_since(Instant::now());
        // A finished run changes no more: its one update is all.
        if !u.live || left.is_zero() {
            break;
        }
        let m = shared.lock();
        let version = m.version();
        drop(
            shared
                .changed
                .wait_timeout_while(m, left, |m| m.version() == version)
                .unwrap_or_else(|e| e.into_inner()),
        );
    }
    w.write_all(b"0\r\n\r\n")?;
    w.flush()?;
    Ok(())
}

/// One chunk of a chunked body, sent at once.
fn write_chunk(w: &mut impl Write, bytes: &[u8]) -> std::io::Result<()> {
    write!(w, "{:x}\r\n", bytes.len())?;
    w.write_all(bytes)?;
    w.write_all(b"\r\n")?;
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routes() {
        assert_eq!(route("GET", "/"), Route::Page);
        assert_eq!(route("GET", "/index.html"), Route::Page);
        assert_eq!(route("GET", "/state"), Route::State { cursor: None });
        assert_eq!(
            route("GET", "/events?x=1&cursor=ab:1:2:3:4:5"),
            Route::Events {
                cursor: Some("ab:1:2:3:4:5".into())
            }
        );
        assert_eq!(
            route("GET", "/state?cursor="),
            Route::State { cursor: None }
        );
        assert_eq!(route("GET", "/favicon.ico"), Route::NotFound);
        assert_eq!(route("POST", "/"), Route::Method);
    }

    #[test]
    fn sse_frames_are_one_data_line() {
        let json = serde_json::to_string(&serde_json::json!({"text": "a\nb"})).unwrap();
        let f = sse_frame("t:1", &json);
        assert_eq!(f.lines().filter(|l| l.starts_with("data: ")).count(), 1);
        assert!(f.starts_with("id: t:1\nevent: update\n") && f.ends_with("\n\n"));
    }

    #[test]
    fn the_page_is_self_contained() {
        // No script or style from elsewhere: the page works offline, from the binary alone.
        assert!(!PAGE.contains("src=\"http") && !PAGE.contains("href=\"http"));
        for id in ["floor", "modules", "buses", "events", "slider"] {
            assert!(PAGE.contains(&format!("id=\"{id}\"")), "page lacks #{id}");
        }
    }
}
