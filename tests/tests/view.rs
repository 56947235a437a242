//! End-to-end test of `ckbot view`, the web page: a real quadruped16 run told to walk, the
//! page's server on a free port, and the page itself opened in Debian's headless Chromium,
//! live and again once the run has finished (the time slider, a replayed moment).
//!
//! What is checked without a browser: the one line on stdout, `/state`, and the server-sent
//! events (a live stream carries the robot moving; a reconnect with the last event id gets
//! only what it missed; a finished run's stream is one update and ends). With Chromium
//! (`--dump-dom`): 16 modules drawn, the walk decision in the event list, the robot's path of
//! more than one point, its pose differing between a live and a finished dump, the slider on
//! the finished run. Screenshots (`--screenshot`) go to `$CARGO_TARGET_TMPDIR/view/`; one of
//! them is `docs/view.png`, copied by hand.
//!
//! Chromium missing: the browser part is skipped with a message, except under `CI`, where
//! `.ci/run` installs it and its absence fails the test.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;
use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

/// The run every check of the main test looks at (the command).
const LAUNCH: [&str; 6] = [
    "--speed",
    "4",
    "--duration",
    "30",
    "--at",
    "1:broadcast:walk",
];

/// A `ckbot view` this test started: killed and reaped when dropped.
struct View {
    child: Child,
    port: u16,
    url: String,
    /// What it printed on stdout after its first line (it should print nothing more).
    rest: Option<std::thread::JoinHandle<String>>,
}

impl View {
    fn start(dir: &Path) -> View {
        let mut child = Command::new(EXE)
            .args(["view", "--port", "0", "--run-dir"])
            .arg(dir)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start ckbot view");
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, rx) = mpsc::channel();
        let rest = std::thread::spawn(move || {
            let mut r = BufReader::new(stdout);
            let mut first = String::new();
            let _ = r.read_line(&mut first);
            let _ = tx.send(first);
            let mut rest = String::new();
            let _ = r.read_to_string(&mut rest);
            rest
        });
        let first = rx
            .recv_timeout(Duration::from_secs(60))
            .expect("ckbot view printed no line within 60 s");
        let url = first
            .strip_prefix("ckbot view: serving ")
            .and_then(|l| l.strip_suffix('\n'))
            .unwrap_or_else(|| panic!("not the serving line: {first:?}"))
            .to_string();
        let port = url
            .strip_prefix("http://127.0.0.1:")
            .and_then(|p| p.strip_suffix('/'))
            .and_then(|p| p.parse::<u16>().ok())
            .unwrap_or_else(|| panic!("not a local URL with a port: {url}"));
        assert_ne!(port, 0, "--port 0 picks a real port");
        View {
            child,
            port,
            url,
            rest: Some(rest),
        }
    }

    /// Stops the server; returns what it printed on stdout after its first line.
    fn stop(mut self) -> String {
        let _ = self.child.kill();
        let _ = self.child.wait();
        self.rest
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for View {
    fn drop(&mut self) {
        // The server this test started.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn connect(port: u16) -> TcpStream {
    let s = TcpStream::connect(("127.0.0.1", port)).expect("connect to ckbot view");
    // A server that stops answering fails the test instead of hanging it.
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    s
}

/// `GET path` (one request, `Connection: close`): the status line's code and the body.
fn get(port: u16, path: &str) -> (u16, String) {
    let mut s = connect(port);
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).expect("read the response");
    let (head, body) = text.split_once("\r\n\r\n").expect("a header and a body");
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status: {head}"));
    let chunked = head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked");
    (
        code,
        if chunked {
            dechunk(body)
        } else {
            body.to_string()
        },
    )
}

/// A chunked body's content (the server chunks a large body).
fn dechunk(mut body: &str) -> String {
    let mut out = String::new();
    loop {
        let (size, rest) = body.split_once("\r\n").expect("a chunk size line");
        let n = usize::from_str_radix(size.trim(), 16).expect("a hex chunk size");
        if n == 0 {
            return out;
        }
        out.push_str(&rest[..n]);
        body = rest[n..].strip_prefix("\r\n").expect("a chunk's end");
    }
}

fn state(port: u16) -> Value {
    let (code, body) = get(port, "/state");
    assert_eq!(code, 200, "{body}");
    serde_json::from_str(&body).expect("/state is JSON")
}

/// One event stream read to its end (the server ends each one): its updates and their ids.
/// `last` is sent as `Last-Event-ID`, as a reconnecting browser does.
fn stream(port: u16, last: Option<&str>) -> Vec<(String, Value)> {
    let mut s = connect(port);
    let resume = last.map_or(String::new(), |id| format!("Last-Event-ID: {id}\r\n"));
    write!(
        s,
        "GET /events HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: text/event-stream\r\n{resume}\
         Connection: close\r\n\r\n"
    )
    .unwrap();
    let mut r = BufReader::new(s);
    let mut head = String::new();
    loop {
        let mut line = String::new();
        if r.read_line(&mut line).expect("read the stream's header") == 0 || line == "\r\n" {
            break;
        }
        head.push_str(&line);
    }
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(head.contains("text/event-stream"), "{head}");
    // Chunked: the chunk sizes are lines of their own, every frame lies inside one chunk.
    let mut out = Vec::new();
    let mut id = String::new();
    for line in r.lines() {
        let line = line.expect("read the stream");
        if let Some(v) = line.strip_prefix("id: ") {
            id = v.to_string();
        } else if let Some(json) = line.strip_prefix("data: ") {
            let v: Value = serde_json::from_str(json).expect("an update is JSON");
            out.push((id.clone(), v));
        }
    }
    out
}

/// The robot's pose in an update: x, y, heading.
fn pose(u: &Value) -> Option<(f64, f64, f64)> {
    let p = &u["now"]["floor"]["pose"];
    Some((
        p["x"].as_f64()?,
        p["y"].as_f64()?,
        p["heading_deg"].as_f64()?,
    ))
}

/// Two poses apart (walking moves x and y, turning the heading).
fn differ(a: (f64, f64, f64), b: (f64, f64, f64)) -> bool {
    (a.0 - b.0).abs() > 1e-3 || (a.1 - b.1).abs() > 1e-3 || (a.2 - b.2).abs() > 0.05
}

/// The live part without a browser: the stream shows the robot moving, and a reconnect with
/// the last id gets only what came after it.
fn check_live_stream(port: u16) {
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut poses: Vec<(f64, f64, f64)> = Vec::new();
    let mut last: Option<String> = None;
    let mut resumed = false;
    let mut have_path = 0;
    while Instant::now() < deadline {
        let updates = stream(port, last.as_deref());
        assert!(!updates.is_empty(), "a stream carries at least one update");
        let (first_id, first) = &updates[0];
        if last.is_some() {
            // Resumed: not everything again, only what came after our cursor.
            assert_eq!(first["full"], false, "a reconnect with an id resumes");
            assert_eq!(
                first["path"]["from"], have_path,
                "the path goes on where it was"
            );
            resumed = true;
        } else {
            assert_eq!(first["full"], true);
        }
        let _ = first_id;
        for (id, u) in &updates {
            have_path = u["path"]["from"].as_u64().unwrap() as usize
                + u["path"]["items"].as_array().unwrap().len();
            if u["now"]["run"]["live"] == true
                && let Some(p) = pose(u)
            {
                poses.push(p);
            }
            last = Some(id.clone());
        }
        let moved = poses.iter().any(|p| differ(*p, poses[0]));
        if moved && resumed {
            return;
        }
        if updates.last().unwrap().1["now"]["run"]["live"] == false {
            break;
        }
    }
    panic!("the live stream never showed the robot move and a resume (live poses {poses:?})");
}

/// Chromium (`chromium` on Debian) or `None` with a message; under `CI` it must be there.
fn chromium() -> Option<PathBuf> {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .flat_map(|d| [d.join("chromium"), d.join("chromium-browser")])
            .find(|p| p.is_file())
    });
    if found.is_none() {
        assert!(
            std::env::var_os("CI").is_none(),
            "chromium is not installed (.ci/run installs it with apt-get)"
        );
        eprintln!("SKIPPED: the browser part of tests/tests/view.rs (no chromium on PATH)");
    }
    found
}

/// Where the screenshots are kept.
fn out_dir() -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("view");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Headless Chromium on `url` with `args` (its own profile, so runs never meet); its stdout.
/// `None` if it did not end in time (it is killed) or failed.
fn browse(chromium: &Path, url: &str, args: &[&str]) -> Option<String> {
    let profile = tempfile::tempdir().unwrap();
    let child = Command::new(chromium)
        .args([
            "--headless",
            "--disable-gpu",
            "--no-sandbox",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .args(args)
        .arg(url)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start chromium");
    let (code, out, err) = finish(child, Duration::from_secs(90));
    if code != Some(0) {
        let tail: Vec<&str> = err.lines().rev().take(5).collect();
        eprintln!("chromium on {url} ended {code:?}: {tail:?}");
        return None;
    }
    Some(out)
}

/// The page's DOM after it has read `/state` and (live) one event stream: Chromium's virtual
/// time waits for the network to go quiet, which a live stream is every 2 s.
fn dump(chromium: &Path, url: &str) -> Option<Dom> {
    browse(chromium, url, &["--virtual-time-budget=100", "--dump-dom"]).map(Dom)
}

fn screenshot(chromium: &Path, url: &str, name: &str) -> Option<PathBuf> {
    let file = out_dir().join(name);
    let _ = std::fs::remove_file(&file);
    let shot = format!("--screenshot={}", file.display());
    browse(
        chromium,
        url,
        &["--virtual-time-budget=100", "--window-size=1280,900", &shot],
    )?;
    file.is_file().then_some(file)
}

/// A dumped DOM, read by the ids and `data-` attributes the page writes for this purpose.
struct Dom(String);

impl Dom {
    /// Every start tag that begins with `start` (`<g class="module`), up to its `>`.
    fn tags(&self, start: &str) -> Vec<&str> {
        self.0
            .match_indices(start)
            .map(|(i, _)| {
                let t = &self.0[i..];
                &t[..t.find('>').unwrap_or(t.len())]
            })
            .collect()
    }

    /// The tag with this id.
    fn by_id(&self, id: &str) -> Option<&str> {
        let at = self.0.find(&format!("id=\"{id}\""))?;
        let start = self.0[..at].rfind('<')?;
        let t = &self.0[start..];
        Some(&t[..t.find('>').unwrap_or(t.len())])
    }

    fn attr<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
        let key = format!(" {name}=\"");
        let at = tag.find(&key)? + key.len();
        tag[at..].split('"').next()
    }

    /// The text right inside the element with this id (up to its first child or its end).
    fn text(&self, id: &str) -> Option<&str> {
        let at = self.0.find(&format!("id=\"{id}\""))?;
        let t = &self.0[at..];
        let t = &t[t.find('>')? + 1..];
        Some(&t[..t.find('<').unwrap_or(t.len())])
    }

    fn id_attr(&self, id: &str, name: &str) -> Option<&str> {
        Dom::attr(self.by_id(id)?, name)
    }

    fn modules(&self) -> Vec<&str> {
        self.tags("<g class=\"module")
    }

    fn module_states(&self) -> Vec<&str> {
        self.modules()
            .iter()
            .filter_map(|t| Dom::attr(t, "data-state"))
            .collect()
    }

    fn status(&self) -> Option<&str> {
        self.id_attr("status", "data-live")
    }

    fn path_points(&self) -> usize {
        self.id_attr("path", "data-points")
            .and_then(|n| n.parse().ok())
            .unwrap_or(0)
    }

    /// The robot's pose as drawn: x, y, heading (world frame).
    fn robot(&self) -> Option<(f64, f64, f64)> {
        let n = |a: &str| self.id_attr("robot", a)?.parse::<f64>().ok();
        Some((n("data-x")?, n("data-y")?, n("data-heading")?))
    }

    /// The path's first point (world frame; the SVG's y points down).
    fn path_start(&self) -> Option<(f64, f64)> {
        let first = self.id_attr("path", "points")?.split_whitespace().next()?;
        let (x, y) = first.split_once(',')?;
        Some((x.parse().ok()?, -y.parse::<f64>().ok()?))
    }

    /// The event list's lines (text only).
    fn events(&self) -> Vec<&str> {
        let Some(at) = self.0.find("id=\"events\"") else {
            return Vec::new();
        };
        let list = &self.0[at..];
        let list = &list[..list.find("</ol>").unwrap_or(list.len())];
        list.split("<li")
            .skip(1)
            .filter_map(|li| li.split_once('>').map(|(_, t)| t))
            .map(|t| t.split("</li>").next().unwrap_or(t))
            .collect()
    }

    fn summary(&self) -> String {
        format!(
            "status {:?}, modules {:?}, path {}, robot {:?}, updates {:?}, {} events",
            self.status(),
            self.module_states(),
            self.path_points(),
            self.robot(),
            self.id_attr("feed", "data-updates"),
            self.events().len()
        )
    }
}

fn walk_decided(dom: &Dom) -> bool {
    dom.events().iter().any(|e| e.contains("decided walk"))
}

#[test]
fn the_page_follows_a_live_run_and_replays_it_when_finished() {
    let browser = chromium();
    let dir = run_dir("view");
    let launcher = spawn_launch(EXE, "quadruped16", &dir, &LAUNCH);
    assert!(
        wait_for(Duration::from_secs(60), || processes(&dir).is_some()),
        "the launcher wrote no processes.json"
    );
    let view = View::start(&dir);
    let port = view.port;
    // The stream is read beside the browser: both need the run live.
    let live_stream = std::thread::spawn(move || check_live_stream(port));

    let mut live_pose = None;
    if let Some(chromium) = &browser {
        // Live: dumps until one shows the whole robot walking (deadline, not a fixed wait).
        let deadline = Instant::now() + Duration::from_secs(180);
        let mut seen = String::from("no dump");
        let mut failures = 0;
        while Instant::now() < deadline {
            let Some(dom) = dump(chromium, &view.url) else {
                failures += 1;
                assert!(failures < 3, "chromium failed three times (see above)");
                continue;
            };
            seen = dom.summary();
            assert_ne!(
                dom.status(),
                Some("false"),
                "the run ended before the page showed it walking live; last: {seen}"
            );
            let states = dom.module_states();
            let updates: u64 = dom
                .id_attr("feed", "data-updates")
                .and_then(|n| n.parse().ok())
                .unwrap_or(0);
            if dom.status() == Some("true")
                && states.len() == 16
                && states.iter().all(|s| *s == "alive")
                && walk_decided(&dom)
                && dom.path_points() > 1
                && updates >= 1
            {
                // Moving: it stands elsewhere than where its path began.
                let p = dom.robot().expect("the robot's pose");
                let (x0, y0) = dom.path_start().expect("the path's first point");
                assert!(differ(p, (x0, y0, p.2)), "{seen}; path from {x0},{y0}");
                live_pose = Some(p);
                break;
            }
        }
        assert!(
            live_pose.is_some(),
            "no live dump showed the robot walking: {seen}"
        );
        // A still of the live page (it does not follow, so the browser can draw it).
        if let Some(f) = screenshot(chromium, &format!("{}?still", view.url), "live.png") {
            eprintln!("screenshot of the live run: {}", f.display());
        }
    }
    live_stream.join().expect("the live stream check");

    let summary = summary_when_done(launcher, Duration::from_secs(180));
    assert!(all_alive_at_end(&summary), "{summary}");
    // The server sees the run end at its next poll.
    let mut s = Value::Null;
    assert!(
        wait_for(Duration::from_secs(60), || {
            s = state(port);
            s["now"]["run"]["live"] == false
        }),
        "the page never saw the run finish"
    );
    let now = &s["now"];
    assert_eq!(now["modules"].as_array().unwrap().len(), 16);
    assert_eq!(now["layout"]["drawn"].as_array().unwrap().len(), 16);
    assert_eq!(now["layout"]["from_world"], true);
    assert!(s["path"]["items"].as_array().unwrap().len() > 1);
    assert!(
        !s["bins"]["items"].as_array().unwrap().is_empty(),
        "bus rates"
    );
    assert!(now["buses"][0]["frames"].as_u64().unwrap() > 0);
    assert_eq!(now["skipped"]["lines"], 0, "{}", now["skipped"]);
    // A finished run's stream: its one update, then the end (read_to_end returned).
    let finished = stream(port, None);
    assert_eq!(finished.len(), 1);
    assert_eq!(finished[0].1["now"]["run"]["live"], false);

    if let Some(chromium) = &browser {
        let dom = dump(chromium, &view.url).expect("a dump of the finished run");
        let seen = dom.summary();
        assert_eq!(dom.status(), Some("false"), "{seen}");
        let replay = dom.by_id("replay").expect("the replay bar");
        assert!(!replay.contains("hidden"), "the slider is shown: {replay}");
        let end: f64 = dom
            .id_attr("slider", "max")
            .and_then(|m| m.parse().ok())
            .expect("the slider's end");
        assert!(end > 20.0, "the slider spans the run: {end}");
        let states = dom.module_states();
        assert_eq!(states.len(), 16, "{seen}");
        assert!(states.iter().all(|s| *s == "stopped"), "{seen}");
        assert!(walk_decided(&dom), "{seen}");
        let points = dom.path_points();
        assert!(points > 1, "{seen}");
        let end_pose = dom.robot().expect("the robot");
        // (Not asserted: a scenario timeline that stops the robot early may have stopped it
        // before the live dump; the replayed middle below must differ.)
        eprintln!(
            "pose live {:?}, at the end {end_pose:?}",
            live_pose.unwrap()
        );
        // The slider's middle: every module alive then, and less of the path walked.
        let mid_t = format!("{:.1}", end / 2.0);
        let mid = format!("{}?t={mid_t}", view.url);
        let dom = dump(chromium, &mid).expect("a dump of the replayed middle");
        let seen = dom.summary();
        let states = dom.module_states();
        assert_eq!(states.len(), 16, "{seen}");
        assert!(states.iter().all(|s| *s == "alive"), "{seen}");
        assert!(dom.path_points() < points, "{seen}");
        assert_eq!(dom.text("slider-t"), Some(format!("{mid_t} s").as_str()));
        let mid_pose = dom.robot().expect("the robot");
        assert!(
            differ(mid_pose, end_pose),
            "two moments of the run, two poses: {mid_pose:?} at {mid_t} s, {end_pose:?} at the end"
        );
        let shot = screenshot(chromium, &view.url, "finished.png")
            .expect("a screenshot of the finished run");
        let size = std::fs::metadata(&shot).unwrap().len();
        assert!(size > 10_000, "a drawn page, not a blank one: {size} bytes");
        eprintln!("screenshot of the finished run: {}", shot.display());
    }
    let rest = view.stop();
    assert_eq!(rest, "", "exactly one line on stdout");
}

#[test]
fn a_missing_run_folder_or_a_taken_port_is_a_clear_error() {
    let dir = run_dir("view-errors");
    let missing = dir.path().join("no-such-run");
    let os = std::ffi::OsStr::new;
    let (code, out, err) = ckbot(
        EXE,
        &[
            os("view"),
            os("--port"),
            os("0"),
            os("--run-dir"),
            missing.as_os_str(),
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(out.is_empty(), "{out}");
    assert!(
        err.contains("ckbot view") && err.contains("no-such-run"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");

    std::fs::create_dir_all(dir.path()).unwrap();
    let taken = std::net::TcpListener::bind(("127.0.0.1", 0)).unwrap();
    let port = taken.local_addr().unwrap().port().to_string();
    let (code, out, err) = ckbot(
        EXE,
        &[
            os("view"),
            os("--port"),
            os(&port),
            os("--run-dir"),
            dir.path().as_os_str(),
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(out.is_empty(), "{out}");
    assert!(
        err.contains(&format!("cannot listen on 127.0.0.1:{port}")),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

/// A finished self-reassembly run (`sae-dock`: torso and left leg dock once) on the page: each
/// cluster a bar of its four modules from the back to the front end module, its controller's
/// phase, its path, and the dock between them.
#[test]
fn the_page_draws_a_self_reassembly_floor_with_its_clusters_and_the_dock() {
    let dir = run_dir("view-sae");
    let launch = std::process::Command::new(EXE)
        .args(["launch", "sae-dock", "--speed", "10", "--json", "--run-dir"])
        .arg(&*dir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start ckbot launch");
    let (code, _, err) = finish(launch, Duration::from_secs(180));
    assert_eq!(code, Some(0), "sae-dock reassembles: {err}");
    let view = View::start(&dir);
    let now = &state(view.port)["now"];
    let clusters = now["sae"]["clusters"].as_array().expect("an SAE floor");
    let torso = clusters.iter().find(|c| c["role"] == "torso").unwrap();
    // T1..T4 are 0xa4..0xa1 (fig 5.4): T4 = 0xa1 is the front end module, which docked.
    // Modules by address: the torso is segment 0, the left leg segment 1 (`can1-0x..`).
    assert_eq!(
        torso["modules"],
        serde_json::json!(["0xa4", "0xa3", "0xa2", "0xa1"])
    );
    let left = clusters.iter().find(|c| c["role"] == "left").unwrap();
    let left_modules = left["modules"].as_array().expect("the left leg's modules");
    assert!(
        left_modules.len() == 4
            && left_modules
                .iter()
                .all(|m| m.as_str().is_some_and(|t| t.starts_with("can1-0x"))),
        "{left}"
    );
    assert_eq!(
        now["sae"]["docks"].as_array().map(Vec::len),
        Some(1),
        "{now}"
    );
    let Some(chromium) = chromium() else { return };
    let dom = dump(&chromium, &format!("{}?still", view.url)).expect("chromium dumps the page");
    for role in ["torso", "left"] {
        let g = dom
            .by_id(&format!("cluster-{role}"))
            .unwrap_or_else(|| panic!("cluster {role} drawn"));
        assert!(
            Dom::attr(g, "data-phase").is_some_and(|p| !p.is_empty()),
            "{g}"
        );
    }
    assert_eq!(dom.tags("<g class=\"module").len(), 8, "8 modules drawn");
    assert_eq!(dom.tags("<line class=\"dock").len(), 1, "the dock drawn");
    screenshot(&chromium, &format!("{}?still", view.url), "sae.png");
    view.stop();
}
