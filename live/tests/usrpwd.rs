//! Issue 14 item 1: zenoh user/password authentication from the session
//! settings (`--auth-user`, `--auth-password-file`, `--auth-dictionary`):
//! only a peer presenting a user and password of the listener's dictionary
//! opens a session; bad files are refused before zenoh sees them.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use teleop_live::session::{
    free_loopback_port, loopback_endpoint, open_session_with, SessionConfig, UserPassword,
};

fn write_private(dir: &Path, name: &str, text: &str) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    path
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("teleop-usrpwd-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A connect-only peer (no listener of its own, so the hub cannot reach it
/// the other way round) presenting `user`.
fn peer(endpoint: &str, user: Option<(&str, &Path)>) -> SessionConfig {
    SessionConfig {
        connect: vec![endpoint.to_string()],
        user_password: user.map(|(name, file)| UserPassword {
            user: Some((name.to_string(), file.to_path_buf())),
            dictionary: None,
        }),
        ..SessionConfig::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_a_peer_with_a_dictionary_entry_opens_a_session() {
    let dir = temp_dir("session");
    let dictionary = write_private(&dir, "users.txt", "alice:open sesame\nbob:hunter2\n");
    let right = write_private(&dir, "alice.pw", "open sesame\n");
    let wrong = write_private(&dir, "wrong.pw", "open simsim\n");
    let endpoint = loopback_endpoint(free_loopback_port().unwrap());
    let hub = open_session_with(&SessionConfig {
        user_password: Some(UserPassword { user: None, dictionary: Some(dictionary) }),
        ..SessionConfig::listening(endpoint.clone())
    })
    .await
    .unwrap();
    let sub = hub.declare_subscriber("teleop/test/auth").await.unwrap();
    let peers = [
        (1u8, open_session_with(&peer(&endpoint, Some(("alice", &right)))).await.unwrap()),
        (2u8, open_session_with(&peer(&endpoint, Some(("alice", &wrong)))).await.unwrap()),
        (3u8, open_session_with(&peer(&endpoint, Some(("mallory", &right)))).await.unwrap()),
        (4u8, open_session_with(&peer(&endpoint, None)).await.unwrap()),
    ];
    // Every peer puts its tag for two seconds; the hub hears only alice.
    let mut heard = std::collections::BTreeSet::new();
    let deadline = Instant::now() + Duration::from_secs(2);
    while Instant::now() < deadline {
        for (tag, session) in &peers {
            session.put("teleop/test/auth", vec![*tag]).await.unwrap();
        }
        while let Ok(Some(sample)) = sub.try_recv() {
            heard.insert(sample.payload().to_bytes()[0]);
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(heard, std::collections::BTreeSet::from([1]), "the hub heard {heard:?}");
    let connected: Vec<_> = hub.info().peers_zid().await.collect();
    assert_eq!(connected, vec![peers[0].1.zid()], "only alice's session is open");
}

#[test]
fn bad_user_password_settings_are_refused_with_the_reason() {
    let dir = temp_dir("refused");
    let ok = write_private(&dir, "ok.pw", "secret\n");
    let empty = write_private(&dir, "empty.pw", "\n");
    let bad_dictionary = write_private(&dir, "bad.txt", "alice:secret\nbob\n");
    let no_users = write_private(&dir, "none.txt", "\n\n");
    let refused = |user_password: UserPassword| {
        SessionConfig { user_password: Some(user_password), ..SessionConfig::default() }
            .to_zenoh_config()
            .unwrap_err()
            .to_string()
    };
    let user =
        |name: &str, file: &Path| UserPassword { user: Some((name.into(), file.into())), dictionary: None };
    let error = refused(user("alice", &dir.join("missing.pw")));
    assert!(error.contains("missing.pw"), "{error}");
    let error = refused(user("alice", &empty));
    assert!(error.contains("empty.pw") && error.contains("non-empty"), "{error}");
    let error = refused(user("al:ice", &ok));
    assert!(error.contains("al:ice"), "{error}");
    let dictionary = |file: &Path| UserPassword { user: None, dictionary: Some(file.into()) };
    let error = refused(dictionary(&bad_dictionary));
    assert!(error.contains("bad.txt line 2") && error.contains("user:password"), "{error}");
    let error = refused(dictionary(&no_users));
    assert!(error.contains("names no user"), "{error}");
    // And what is right reaches zenoh's configuration.
    let config = SessionConfig { user_password: Some(user("alice", &ok)), ..SessionConfig::default() }
        .to_zenoh_config()
        .unwrap();
    assert_eq!(config.get_json("transport/auth/usrpwd/user").unwrap(), "\"alice\"");
    assert_eq!(config.get_json("transport/auth/usrpwd/password").unwrap(), "\"secret\"");
}
