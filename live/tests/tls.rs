//! TLS and mutual TLS on zenoh sessions (issue 14): `teleop certs`'s files,
//! the checks that refuse bad ones at start, and sessions that let in only
//! holders of a certificate from the same CA. Ports are picked at run time.

use std::path::{Path, PathBuf};
use std::time::Duration;
use teleop_live::session::{free_loopback_port, open_session_with, NodeRole, SessionConfig, TlsSource};
use teleop_live::tls::{make_certs, unix_now_s, TlsFiles};

fn fresh_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("teleop-tls-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn names(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

fn tls(dir: &Path, name: &str) -> Option<TlsSource> {
    Some(TlsSource { dir: dir.to_path_buf(), name: Some(name.to_string()), role: None })
}

#[test]
fn certs_are_written_privately_and_a_later_run_signs_with_the_same_ca() {
    use std::os::unix::fs::PermissionsExt;
    let dir = fresh_dir("make");
    let now = unix_now_s();
    let made = make_certs(&dir, &names(&["relay", "ground"]), &[], 30, now, false).unwrap();
    assert!(made.new_ca);
    assert_eq!(made.written.len(), 6, "{:?}", made.written);
    for path in &made.written {
        let mode = std::fs::metadata(path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{}", path.display());
    }
    for name in ["relay", "ground"] {
        TlsFiles::in_dir(&dir, name).check(now).unwrap();
    }
    // A node added later, by a second run on the same directory.
    let later = make_certs(&dir, &names(&["vehicle-7"]), &names(&["10.0.0.7"]), 30, now, false).unwrap();
    assert!(!later.new_ca, "the existing CA signs");
    TlsFiles::in_dir(&dir, "vehicle-7").check(now).unwrap();
    // Nothing is overwritten without being asked.
    let again = make_certs(&dir, &names(&["ground"]), &[], 30, now, false).unwrap_err();
    assert!(again.to_string().contains("exists"), "{again}");
    let bad = make_certs(&dir, &names(&["../escape"]), &[], 30, now, false).unwrap_err();
    assert!(bad.to_string().contains("must be letters"), "{bad}");
}

#[test]
fn missing_expired_early_foreign_and_mismatched_files_are_refused_with_the_reason() {
    let now = unix_now_s();
    let dir = fresh_dir("check");
    make_certs(&dir, &names(&["ground", "relay"]), &[], 30, now, false).unwrap();
    let good = TlsFiles::in_dir(&dir, "ground");
    good.check(now).unwrap();

    let missing = TlsFiles::in_dir(&dir, "nobody").check(now).unwrap_err();
    let chain = format!(
        "{missing}: {}",
        std::error::Error::source(&missing).map(|s| s.to_string()).unwrap_or_default()
    );
    assert!(chain.contains("nobody.pem") && chain.contains("cannot read"), "{chain}");

    // Valid for 30 days from now: expired in 31, not yet valid 2 days ago.
    let expired = good.check(now + 31 * 86_400).unwrap_err().to_string();
    assert!(expired.contains("expired"), "{expired}");
    let early = good.check(now - 2 * 86_400).unwrap_err().to_string();
    assert!(early.contains("not valid before"), "{early}");

    // A certificate of another run's CA, against this CA.
    let other = fresh_dir("check-other");
    make_certs(&other, &names(&["ground"]), &[], 30, now, false).unwrap();
    let foreign = TlsFiles { cert: other.join("ground.pem"), key: other.join("ground.key"), ..good.clone() };
    let foreign = foreign.check(now).unwrap_err().to_string();
    assert!(foreign.contains("different `teleop certs` runs"), "{foreign}");

    // The relay's key with the ground's certificate.
    let swapped = TlsFiles { key: dir.join("relay.key"), ..good.clone() };
    let swapped = swapped.check(now).unwrap_err().to_string();
    assert!(swapped.contains("is not the key of the certificate"), "{swapped}");

    // And the session refuses to open on any of them, before zenoh is asked.
    let config = SessionConfig { tls: tls(&dir, "nobody"), ..SessionConfig::listening("quic/127.0.0.1:0") };
    assert!(config.to_zenoh_config().is_err());
    let plain = SessionConfig { tls: tls(&dir, "ground"), ..SessionConfig::listening("tcp/127.0.0.1:0") };
    let plain = plain.to_zenoh_config().unwrap_err().to_string();
    assert!(plain.contains("is not TLS"), "{plain}");
}

#[test]
fn role_defaults_go_over_tls_with_the_roles_certificate() {
    let dir = PathBuf::from("certs");
    let config = SessionConfig {
        tls: Some(TlsSource { dir: dir.clone(), name: None, role: None }),
        ..Default::default()
    }
    .or_role_default(NodeRole::Ground);
    assert_eq!(config.connect, vec!["quic/127.0.0.1:7450"]);
    assert_eq!(config.listen, vec!["quic/127.0.0.1:0"]);
    assert_eq!(config.tls.unwrap().name.as_deref(), Some("ground"));
    let relay = SessionConfig { tls: Some(TlsSource { dir, name: None, role: None }), ..Default::default() }
        .or_role_default(NodeRole::NetsimVehicleSide);
    assert_eq!(relay.listen, vec!["quic/127.0.0.1:7451"]);
    assert_eq!(relay.tls.unwrap().name.as_deref(), Some("relay"));
}

/// Samples `sub` receives within `wait`.
async fn received(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    wait: Duration,
) -> usize {
    let mut n = 0;
    while let Ok(Ok(_)) = tokio::time::timeout(wait, sub.recv_async()).await {
        n += 1;
    }
    n
}

/// The failure cases: a stranger over plain TCP, a QUIC (TLS 1.3) client
/// without a certificate, and one whose certificate comes from another CA
/// all try to read a mutual-TLS network; none receives a single sample,
/// while a node with a certificate of the network's CA receives every one,
/// published from the hub and from itself both ways (the traffic that broke
/// zenoh's TLS-over-TCP link).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_holders_of_the_fleets_certificates_join_a_tls_network() {
    let now = unix_now_s();
    let dir = fresh_dir("net");
    make_certs(&dir, &names(&["relay", "ground"]), &[], 30, now, false).unwrap();
    let other = fresh_dir("net-other");
    make_certs(&other, &names(&["ground"]), &[], 30, now, false).unwrap();
    let port = free_loopback_port().unwrap();
    let hub = open_session_with(&SessionConfig {
        tls: tls(&dir, "relay"),
        ..SessionConfig::listening(format!("quic/127.0.0.1:{port}"))
    })
    .await
    .unwrap();
    let member = open_session_with(&SessionConfig {
        tls: tls(&dir, "ground"),
        listen: vec!["quic/127.0.0.1:0".into()],
        connect: vec![format!("quic/127.0.0.1:{port}")],
        ..SessionConfig::default()
    })
    .await
    .unwrap();
    // Strangers, each through zenoh's own configuration (not ours).
    let plain_tcp = {
        let mut c = zenoh::Config::default();
        c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]")).unwrap();
        c.insert_json5("scouting/multicast/enabled", "false").unwrap();
        zenoh::open(c).await.unwrap()
    };
    let tls_client = |ca: &Path, cert: Option<(&Path, &Path)>| {
        let mut c = zenoh::Config::default();
        c.insert_json5("connect/endpoints", &format!("[\"quic/127.0.0.1:{port}\"]")).unwrap();
        c.insert_json5("scouting/multicast/enabled", "false").unwrap();
        c.insert_json5("transport/link/tls/root_ca_certificate", &format!("{:?}", ca.display().to_string()))
            .unwrap();
        if let Some((cert, key)) = cert {
            c.insert_json5(
                "transport/link/tls/connect_certificate",
                &format!("{:?}", cert.display().to_string()),
            )
            .unwrap();
            c.insert_json5(
                "transport/link/tls/connect_private_key",
                &format!("{:?}", key.display().to_string()),
            )
            .unwrap();
        }
        c
    };
    let no_cert = zenoh::open(tls_client(&dir.join("ca.pem"), None)).await.unwrap();
    let foreign_ca = zenoh::open(tls_client(
        &dir.join("ca.pem"),
        Some((&other.join("ground.pem"), &other.join("ground.key"))),
    ))
    .await
    .unwrap();
    let key = "teleop/v/1/state";
    let back = "teleop/v/1/cmd";
    let member_sub = member.declare_subscriber(key).await.unwrap();
    let hub_sub = hub.declare_subscriber(back).await.unwrap();
    let mut stranger_subs = Vec::new();
    for stranger in [&plain_tcp, &no_cert, &foreign_ca] {
        stranger_subs.push(stranger.declare_subscriber("teleop/**").await.unwrap());
    }
    // Give every connection attempt time to be made (and refused).
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let sent = 20;
    for i in 0..sent {
        hub.put(key, vec![i as u8]).await.unwrap();
        member.put(back, vec![i as u8]).await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(received(&member_sub, Duration::from_millis(500)).await, sent, "the fleet's own node");
    assert_eq!(received(&hub_sub, Duration::from_millis(500)).await, sent, "and back");
    for (sub, who) in
        stranger_subs.iter().zip(["plain TCP", "TLS without a certificate", "another CA's certificate"])
    {
        assert_eq!(received(sub, Duration::from_millis(200)).await, 0, "{who} read the network");
    }
}
