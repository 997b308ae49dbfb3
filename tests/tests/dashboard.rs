//! The web dashboard in headless Chromium (through chromedriver and WebDriver) against a
//! running `ground demo`: both vehicles show live values that change, and a restart button
//! restarts the estimator onboard and on the ground.
//!
//! Needs Debian's `chromium` and `chromium-driver` (`.ci/run` installs them). Without them
//! the test fails, saying so, unless `AIRDATA_SKIP_BROWSER=1` is set. With
//! `AIRDATA_SCREENSHOT=FILE.png` it also saves a screenshot of the dashboard (the README's),
//! `AIRDATA_SCREENSHOT_WAIT_S` seconds (default 3) after the checks.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use fantoccini::{ClientBuilder, Locator};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Driver(Child);

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

async fn wait_for<T, F, Fut>(what: &str, timeout: Duration, mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let start = Instant::now();
    loop {
        if let Some(x) = f().await {
            return x;
        }
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_shows_both_vehicles_live_and_restarts_an_estimator() {
    let chromedriver = std::env::var("CHROMEDRIVER").unwrap_or_else(|_| "chromedriver".into());
    let port = free_port();
    let child = match Command::new(&chromedriver)
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
    {
        Ok(c) => c,
        Err(e) if std::env::var("AIRDATA_SKIP_BROWSER").as_deref() == Ok("1") => {
            eprintln!("skipped (AIRDATA_SKIP_BROWSER=1): cannot start {chromedriver}: {e}");
            return;
        }
        Err(e) => panic!(
            "cannot start {chromedriver} ({e}): install Debian's chromium and chromium-driver \
             (apt-get install chromium chromium-driver), or set AIRDATA_SKIP_BROWSER=1"
        ),
    };
    let _driver = Driver(child);

    // the demo, as `ground demo` runs it, on a free port, recording into a temporary folder
    let dir = tempfile::tempdir().unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let args = ground::DemoArgs {
        http: addr,
        vehicles: 2,
        scenario: "wenz2016".into(),
        token: "demo".into(),
        record: dir.path().to_path_buf(),
        no_record: false,
        rerun_serve: None,
        duration_s: Some(300.0),
    };
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let demo = tokio::spawn(async move {
        ground::demo(&args, listener, async {
            let _ = stop_rx.await;
        })
        .await
    });

    let caps: serde_json::Map<String, serde_json::Value> =
        serde_json::from_value(serde_json::json!({
            "goog:chromeOptions": {
                "binary": std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into()),
                "args": ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                         "--no-first-run", "--disable-background-networking",
                         "--disable-component-update", "--disable-sync",
                         "--disable-dev-shm-usage", "--window-size=1280,900"]
            }
        }))
        .unwrap();
    let client = wait_for("chromedriver", Duration::from_secs(20), || {
        let caps = caps.clone();
        async move {
            ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
                .capabilities(caps)
                .connect(&format!("http://127.0.0.1:{port}"))
                .await
                .ok()
        }
    })
    .await;

    client.goto(&format!("http://{addr}/")).await.unwrap();
    // both vehicles appear
    wait_for("two vehicle cards", Duration::from_secs(20), || async {
        let cards = client
            .find_all(Locator::Css("article.vehicle"))
            .await
            .ok()?;
        (cards.len() == 2).then_some(())
    })
    .await;
    let text = |sel: String| {
        let client = client.clone();
        async move {
            client
                .find(Locator::Css(&sel))
                .await
                .ok()?
                .text()
                .await
                .ok()
        }
    };
    for v in ["sim-1", "sim-2"] {
        let sel = format!("article[data-id='{v}'] .airspeed");
        let first = wait_for("a live airspeed", Duration::from_secs(20), || async {
            text(sel.clone()).await.filter(|t| t.contains('±'))
        })
        .await;
        let speed: f64 = first.split_whitespace().next().unwrap().parse().unwrap();
        assert!((15.0..40.0).contains(&speed), "{v}: airspeed {first}");
        // values change while the vehicle flies
        let t_sel = format!("article[data-id='{v}'] .time");
        let t0 = text(t_sel.clone()).await.unwrap();
        wait_for(
            "the flight time to advance",
            Duration::from_secs(10),
            || async { text(t_sel.clone()).await.filter(|t| *t != t0) },
        )
        .await;
        let alpha = text(format!("article[data-id='{v}'] .alpha"))
            .await
            .unwrap();
        assert!(alpha.contains('±'), "{v}: {alpha}");
        // the recommended estimate names its source next to each readout
        let src = wait_for("the airspeed's source", Duration::from_secs(10), || async {
            text(format!("article[data-id='{v}'] .src-airspeed"))
                .await
                .filter(|t| !t.is_empty())
        })
        .await;
        // (the pitot+GNSS filter's until the turbulence filter converged)
        let airspeed_sources = [
            "from pitot",
            "from calibrated pitot",
            "from turbulence EKF",
            "from pitot+GNSS EKF",
        ];
        assert!(airspeed_sources.contains(&src.as_str()), "{v}: {src}");
        let margin = text(format!("article[data-id='{v}'] .margin-text"))
            .await
            .unwrap();
        assert!(margin.contains("stall at"), "{v}: {margin}");
        let cross = text(format!("article[data-id='{v}'] .cross"))
            .await
            .unwrap();
        assert_eq!(cross, "cross-check ok", "{v}");
        // the pitot's health at a glance: a healthy pitot is learning or healthy, never
        // failed (the demo's flights have none)
        let pitot = wait_for("the pitot badge", Duration::from_secs(10), || async {
            text(format!("article[data-id='{v}'] .pitot"))
                .await
                .filter(|t| !t.is_empty())
        })
        .await;
        assert!(
            ["pitot learning", "pitot healthy"].contains(&pitot.as_str()),
            "{v}: {pitot}"
        );
    }

    // the restart button: token, click, the new epochs reported
    let token = client.find(Locator::Css("#token")).await.unwrap();
    token.send_keys("demo").await.unwrap();
    client
        .find(Locator::Css(
            "article[data-id='sim-1'] button.restart[data-target='both']",
        ))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    let result = wait_for("the restart result", Duration::from_secs(10), || async {
        text("article[data-id='sim-1'] .restart-result".into())
            .await
            .filter(|t| t.contains("epoch"))
    })
    .await;
    assert!(
        result.contains("onboard epoch recommended 1")
            && result.contains("ground restarted recommended"),
        "{result}"
    );
    // a wrong token gets the API's error on the page
    token.clear().await.unwrap();
    token.send_keys("guess").await.unwrap();
    client
        .find(Locator::Css(
            "article[data-id='sim-2'] button.restart[data-target='onboard']",
        ))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    let result = wait_for("the refused restart", Duration::from_secs(10), || async {
        text("article[data-id='sim-2'] .restart-result".into())
            .await
            .filter(|t| t.contains("error"))
    })
    .await;
    assert!(result.contains("401"), "{result}");

    if let Ok(path) = std::env::var("AIRDATA_SCREENSHOT") {
        let wait_s = std::env::var("AIRDATA_SCREENSHOT_WAIT_S")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(3);
        tokio::time::sleep(Duration::from_secs(wait_s)).await;
        let png = client.screenshot().await.unwrap();
        std::fs::write(&path, png).unwrap();
    }
    client.close().await.unwrap();
    stop_tx.send(()).unwrap();
    demo.await.unwrap().unwrap();
}
