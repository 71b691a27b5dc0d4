//! The web toolbox in a real browser: headless Chromium driven over WebDriver
//! (chromedriver; Debian packages `chromium` and `chromium-driver`, which
//! `.ci/run` installs) against `lcec ui` on a synthetic frame directory.
//!
//! WebDriver is JSON over HTTP, so the test speaks it with a few lines over a
//! `TcpStream` rather than a client crate. Screenshots of the main views land
//! in `target/ui-screenshots/` (and in `docs/` with `LCEC_UPDATE_SCREENSHOTS=1`).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lcec::geometry::Extrinsic;
use lcec::io::extrinsic::{extrinsic_from_matrix, read_extrinsic_json};
use lcec::metrics::extrinsic_errors;
use serde_json::{json, Value};

mod common;
use common::{free_tcp_port, http, wait_for_port, Process};

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
const TOKEN: &str = "test-token-1234";

fn json_of(bytes: &[u8]) -> Value {
    serde_json::from_slice(bytes).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(bytes)))
}

fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let clean: Vec<u8> = text.bytes().filter(|c| !matches!(c, b'=' | b'\n' | b'\r')).collect();
    let mut out = Vec::with_capacity(clean.len() * 3 / 4);
    for chunk in clean.chunks(4) {
        let n = chunk.iter().fold(0u32, |acc, &c| (acc << 6) | u32::from(value(c))) << (6 * (4 - chunk.len()));
        let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
        out.extend_from_slice(&bytes[..chunk.len() - 1]);
    }
    out
}

/// A WebDriver session on headless Chromium.
struct Browser {
    port: u16,
    session: String,
    _driver: Process,
}

impl Browser {
    fn start() -> Self {
        assert!(
            Path::new(CHROMIUM).exists() && Path::new(CHROMEDRIVER).exists(),
            "the browser tests need Debian's chromium and chromium-driver (apt-get install chromium chromium-driver)"
        );
        let port = free_tcp_port();
        let driver = Process(
            Command::new(CHROMEDRIVER)
                .arg(format!("--port={port}"))
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        );
        wait_for_port(port, Duration::from_secs(20), "chromedriver");
        let capabilities = json!({ "capabilities": { "alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": { "binary": CHROMIUM, "args": [
                "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-dev-shm-usage", "--window-size=1600,1300"
            ] }
        } } });
        let (code, body) = http(port, "POST", "/session", Some(&capabilities), &[]);
        let body = json_of(&body);
        assert_eq!(code, 200, "{body}");
        let session = body["value"]["sessionId"].as_str().unwrap().to_string();
        Self { port, session, _driver: driver }
    }

    fn command(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let (code, bytes) = http(self.port, method, &format!("/session/{}{path}", self.session), body.as_ref(), &[]);
        let value = json_of(&bytes);
        assert_eq!(code, 200, "{method} {path}: {value}");
        value["value"].clone()
    }

    fn go(&self, url: &str) {
        self.command("POST", "/url", Some(json!({ "url": url })));
    }

    fn script(&self, script: &str) -> Value {
        self.command("POST", "/execute/sync", Some(json!({ "script": script, "args": [] })))
    }

    fn element(&self, css: &str) -> String {
        let found = self.command("POST", "/element", Some(json!({ "using": "css selector", "value": css })));
        found.as_object().and_then(|o| o.values().next()).and_then(|v| v.as_str()).unwrap().to_string()
    }

    fn click(&self, css: &str) {
        let id = self.element(css);
        self.command("POST", &format!("/element/{id}/click"), Some(json!({})));
    }

    fn type_into(&self, css: &str, text: &str) {
        let id = self.element(css);
        self.command("POST", &format!("/element/{id}/value"), Some(json!({ "text": text })));
    }

    fn wait_for(&self, what: &str, within: Duration, script: &str) -> Value {
        let deadline = Instant::now() + within;
        loop {
            let value = self.script(script);
            if value.as_bool() != Some(false) && !value.is_null() {
                return value;
            }
            assert!(Instant::now() < deadline, "{what} within {within:?}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn screenshot(&self, name: &str) {
        let png = base64_decode(self.command("GET", "/screenshot", None).as_str().unwrap());
        assert_eq!(&png[1..4], b"PNG");
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ui-screenshots");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), &png).unwrap();
        if std::env::var_os("LCEC_UPDATE_SCREENSHOTS").is_some() {
            let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs");
            std::fs::create_dir_all(&docs).unwrap();
            std::fs::write(docs.join(name), &png).unwrap();
        }
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = http(self.port, "DELETE", &format!("/session/{}", self.session), None, &[]);
    }
}

fn extrinsic_of(state: &Value) -> Extrinsic {
    let rows = &state["T_camera_lidar"];
    let m = nalgebra::Matrix4::from_fn(|r, c| rows[r][c].as_f64().unwrap());
    extrinsic_from_matrix(&m).unwrap()
}

/// Counts the canvas's pixels that are not black (what the page drew).
const DRAWN: &str = "const c = document.getElementById(ID); if (!c || !c.width) return 0; \
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0; \
    for (let i = 0; i < d.length; i += 4) if (d[i] + d[i + 1] + d[i + 2] > 30) n++; return n;";

#[test]
fn the_toolbox_draws_nudges_calibrates_and_saves_in_a_real_browser() {
    let dir = tempfile::tempdir().unwrap();
    let frame = dir.path().join("frame");
    let sim = Command::new(env!("CARGO_BIN_EXE_lcec")).args(["sim", "--seed", "1"]).arg(&frame).output().unwrap();
    assert!(sim.status.success());
    let truth = read_extrinsic_json(&frame.join("extrinsic_gt.json")).unwrap();
    let port = free_tcp_port();
    let out = dir.path().join("saved.json");
    let _ui = Process(
        Command::new(env!("CARGO_BIN_EXE_lcec"))
            .arg("ui")
            .arg(&frame)
            .args(["--bind", &format!("127.0.0.1:{port}"), "--token", TOKEN, "--out"])
            .arg(&out)
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    );
    wait_for_port(port, Duration::from_secs(30), "lcec ui");
    let state = || json_of(&http(port, "GET", "/api/state", None, &[]).1);
    let browser = Browser::start();
    browser.go(&format!("http://127.0.0.1:{port}/"));

    // The overlay: the image with the projected points.
    let drawn = browser.wait_for("the overlay drawn", Duration::from_secs(30), &format!(
        "const n = (() => {{ {} }})(); return n > 100000 && Number(document.getElementById('overlay').dataset.points) > 1000 ? n : false;",
        DRAWN.replace("ID", "'overlay'")
    ));
    assert!(drawn.as_u64().unwrap() > 100_000, "{drawn}");
    browser.screenshot("ui-overlay.png");
    // Not asserted (a test is no benchmark): the redraw cost, for the README.
    let redraw_ms = browser.script(
        "const t = performance.now(); for (let i = 0; i < 10; i++) drawOverlay(); return (performance.now() - t) / 10;",
    );
    eprintln!("overlay redraw of {} points: {redraw_ms} ms", state()["frames"][0]["points"]);

    // Nudge yaw by 1° with the buttons: the API's extrinsic moves by exactly that.
    let before = extrinsic_of(&state());
    browser.click("#rot-step option[value='1']");
    browser.click("#yaw-plus");
    browser.wait_for(
        "the nudge applied",
        Duration::from_secs(10),
        "return document.getElementById('diag').textContent.includes('undo 1');",
    );
    let after = extrinsic_of(&state());
    let moved = extrinsic_errors(&after, &before);
    assert!((moved.euler_delta_deg[0] - 1.0).abs() < 1e-9, "{moved:?}");
    assert!(
        moved.euler_delta_deg[1].abs() < 1e-9 && moved.euler_delta_deg[2].abs() < 1e-9 && moved.e_t_m < 1e-12,
        "{moved:?}"
    );
    // Keyboard: D is yaw +; then undo twice back to the start.
    let body = browser.element("body");
    browser.command("POST", &format!("/element/{body}/value"), Some(json!({ "text": "d" })));
    browser.wait_for(
        "the key nudge",
        Duration::from_secs(10),
        "return document.getElementById('diag').textContent.includes('undo 2');",
    );
    // The pitch slider: three steps of 1° while dragged.
    browser.script("const s = document.getElementById('pitch-slider'); for (const v of [1, 2, 3]) { s.value = v; s.dispatchEvent(new Event('input')); } s.dispatchEvent(new Event('change'));");
    browser.wait_for(
        "the slider nudges",
        Duration::from_secs(10),
        "return document.getElementById('diag').textContent.includes('undo 5');",
    );
    let slid = extrinsic_errors(&extrinsic_of(&state()), &before);
    assert!((slid.euler_delta_deg[1] - 3.0).abs() < 1e-9, "{slid:?}");
    for _ in 0..5 {
        browser.click("#undo");
    }
    browser.wait_for(
        "five undos",
        Duration::from_secs(10),
        "return document.getElementById('diag').textContent.includes('undo 0, redo 5');",
    );
    assert!(extrinsic_errors(&extrinsic_of(&state()), &before).e_r_deg < 1e-9);

    // The LIP view is rendered by the server at the current extrinsic.
    browser.click("nav button[data-view='lip']");
    let lip = browser.wait_for(
        "the LIP drawn",
        Duration::from_secs(20),
        &format!("const n = (() => {{ {} }})(); return n > 10000 ? n : false;", DRAWN.replace("ID", "'lip'")),
    );
    assert!(lip.as_u64().unwrap() > 10_000);
    browser.screenshot("ui-lip.png");

    // Automatic calibration from the page, against the ground truth.
    browser.click("#calibrate");
    browser.wait_for("the calibration", Duration::from_secs(120), "return document.getElementById('calib-status').textContent.startsWith('done') || document.getElementById('calib-status').textContent === 'failed';");
    let calibrated = state();
    assert_eq!(calibrated["calibration"]["state"], "done", "{}", calibrated["calibration"]);
    let error = extrinsic_errors(&extrinsic_of(&calibrated), &truth);
    assert!(error.e_r_deg < 0.5 && error.e_t_m < 0.05, "{error:?}");
    let reported = &calibrated["errors"]["current"];
    assert!((reported["e_r_deg"].as_f64().unwrap() - error.e_r_deg).abs() < 1e-9);
    browser.click("nav button[data-view='masks']");
    browser.wait_for(
        "the match picture",
        Duration::from_secs(20),
        "const i = document.getElementById('pic-matches'); return i.complete && i.naturalWidth > 0;",
    );
    browser.screenshot("ui-matches.png");
    browser.click("nav button[data-view='cloud']");
    browser.wait_for(
        "the 3D view drawn",
        Duration::from_secs(20),
        &format!("const n = (() => {{ {} }})(); return n > 1000 ? n : false;", DRAWN.replace("ID", "'cloud'")),
    );
    browser.screenshot("ui-3d.png");

    // Save through the page with the token, and read the file back.
    browser.type_into("#token", TOKEN);
    browser.click("#save");
    browser.wait_for(
        "the save",
        Duration::from_secs(10),
        "return document.getElementById('save-result').textContent.startsWith('saved');",
    );
    let saved = read_extrinsic_json(&out).unwrap();
    assert!(extrinsic_errors(&saved, &extrinsic_of(&calibrated)).e_r_deg < 1e-6);

    // Without the token, or with a wrong one: 401, and nothing written.
    std::fs::remove_file(&out).unwrap();
    let (code, _) = http(port, "POST", "/api/save", Some(&json!({ "format": "json" })), &[]);
    assert_eq!(code, 401);
    let (code, _) = http(port, "POST", "/api/save", Some(&json!({})), &[("x-lcec-token", "guess")]);
    assert_eq!(code, 401);
    assert!(!out.exists());
    // Bad and oversized requests are refused with a reason.
    let (code, body) = http(port, "POST", "/api/nudge", Some(&json!({ "axis": "yaw", "amount": 90.0 })), &[]);
    assert_eq!(code, 400, "{}", String::from_utf8_lossy(&body));
    let huge = json!({ "frame": 0, "pairs": vec![json!({ "image": [1.0, 1.0], "lip": [1, 1] }); 5000] });
    let (code, _) = http(port, "POST", "/api/pnp", Some(&huge), &[]);
    assert_eq!(code, 413);
}
