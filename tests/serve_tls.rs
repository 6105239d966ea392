//! `roadctx serve` over MQTT with TLS (feature `tls`: rustls with the ring provider): a CA and
//! a broker certificate for 127.0.0.1 are made at test time with `openssl`; mosquitto listens
//! with TLS on one port and in plain text on another. The daemon subscribes over TLS and the
//! records published on the plain port reach its store; with the wrong CA it never connects.
#![cfg(feature = "tls")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rumqttc::QoS;
use serve_support::{
    certificates, free_port, metric, publisher, rec, tempdir, wait_until, MOSQUITTO,
};

struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn config(dir: &Path, name: &str, tls_port: u16, http: u16, ca: &str) -> std::path::PathBuf {
    let cfg = format!(
        "[store]\npath = \"{}\"\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = \"127.0.0.1:{}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nhost = \"127.0.0.1\"\nport = {tls_port}\nclient_id = \"rsu-tls-{name}\"\nrecords_topic = \"rsu/tls/records\"\nevents_topic = \"rsu/tls/events\"\nstatus_topic = \"rsu/tls/status\"\n[mqtt.tls]\nca_file = \"{}\"\n",
        dir.join(format!("db-{name}")).display(),
        free_port(),
        dir.join(ca).display()
    );
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, cfg).unwrap();
    p
}

#[test]
fn records_arrive_over_tls_and_a_wrong_ca_is_refused() {
    // Both tools are needed (scripts/test.sh installs them): without them the test fails.
    assert!(
        Path::new(MOSQUITTO).exists(),
        "mosquitto is not installed (apt-get install mosquitto)"
    );
    assert!(
        Command::new("openssl").arg("version").output().is_ok(),
        "openssl is not installed (apt-get install openssl)"
    );
    let dir = tempdir("serve-tls");
    certificates(&dir);
    let (plain, tls) = (free_port(), free_port());
    std::fs::write(
        dir.join("mosquitto.conf"),
        format!(
            "per_listener_settings false\nallow_anonymous true\npersistence false\nlistener {plain} 127.0.0.1\nlistener {tls} 127.0.0.1\ncafile {d}/ca.pem\ncertfile {d}/server.pem\nkeyfile {d}/server.key\n",
            d = dir.display()
        ),
    )
    .unwrap();
    let _broker = Kill(
        Command::new(MOSQUITTO)
            .arg("-c")
            .arg(dir.join("mosquitto.conf"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let t0 = Instant::now();
    while TcpStream::connect(("127.0.0.1", tls)).is_err()
        || TcpStream::connect(("127.0.0.1", plain)).is_err()
    {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "mosquitto did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let start = |cfg: &Path, log: &str| {
        Kill(
            Command::new(env!("CARGO_BIN_EXE_roadctx"))
                .args(["serve", "--config"])
                .arg(cfg)
                .stderr(std::fs::File::create(dir.join(log)).unwrap())
                .spawn()
                .unwrap(),
        )
    };

    // the wrong CA: the handshake fails, the daemon keeps running and retrying, unconnected
    let http_bad = free_port();
    let bad = start(
        &config(&dir, "bad", tls, http_bad, "other-ca.pem"),
        "bad.log",
    );
    assert!(wait_until(20, || metric(
        http_bad,
        "roadctx_mqtt_connected"
    )
    .is_some()));

    // the right CA: connected over TLS; records published in plain text reach the store
    let http = free_port();
    let mut good = start(&config(&dir, "good", tls, http, "ca.pem"), "good.log");
    assert!(
        wait_until(30, || metric(http, "roadctx_mqtt_connected") == Some(1.0)),
        "no TLS connection; log: {}",
        std::fs::read_to_string(dir.join("good.log")).unwrap_or_default()
    );
    let pubc = publisher(plain, "t-tls-pub");
    for k in 0..10u32 {
        pubc.publish(
            "rsu/tls/records",
            QoS::AtLeastOnce,
            false,
            rec(k, &format!("t{k}"), 3.0, "rsu-tls"),
        )
        .unwrap();
    }
    assert!(
        wait_until(20, || metric(http, "roadctx_records_accepted_total")
            == Some(10.0)),
        "records did not arrive over TLS"
    );
    assert_eq!(
        metric(http_bad, "roadctx_mqtt_connected"),
        Some(0.0),
        "connected although the broker's certificate is not signed by its CA"
    );
    let bad_log = std::fs::read_to_string(dir.join("bad.log")).unwrap();
    eprintln!("wrong CA, the daemon's log:\n{bad_log}");
    assert!(
        bad_log.contains("cannot connect to") && bad_log.to_lowercase().contains("certificate"),
        "the refusal does not say why: {bad_log}"
    );
    Command::new("kill")
        .arg("-TERM")
        .arg(good.0.id().to_string())
        .status()
        .unwrap();
    assert!(good.0.wait().unwrap().success());
    drop(bad);
    let _ = std::fs::remove_dir_all(&dir);
}
