//! Configuration: defaults, TOML schema, and refusals that name the field.

use teleop_netsim::{ConfigError, DelayLine, Distribution, LinkConfig, LossModel, NetsimConfig, Ordering};

fn invalid_message(config: &NetsimConfig) -> String {
    config.validate().unwrap_err().to_string()
}

#[test]
fn default_is_a_perfect_link_and_validates() {
    let config = NetsimConfig::default();
    config.validate().unwrap();
    assert_eq!(config.forward.delay_s, 0.0);
    assert_eq!(config.forward.loss.model, LossModel::None);
    assert_eq!(config.forward.ordering, Ordering::Overtake);
    assert_eq!(NetsimConfig::from_toml_str("").unwrap(), config);
}

#[test]
fn toml_schema_round_trips() {
    let text = r#"
[forward]
delay_s = 0.1
jitter_s = 0.01
distribution = "pareto-normal"
correlation = 0.25
duplicate = 0.001
reorder = 0.01
reorder_gap = 5
rate_bytes_per_s = 125000.0
overhead_bytes = 28
queue_limit_packets = 100
outages = [[10.0, 12.5]]
[forward.loss]
model = "gilbert-elliott"
p = 0.01
r = 0.3
one_minus_h = 0.9
one_minus_k = 0.001

[backward]
delay_s = 0.05
ordering = "fifo"
[backward.loss]
model = "bernoulli"
p = 0.02
"#;
    let config = NetsimConfig::from_toml_str(text).unwrap();
    assert_eq!(config.forward.distribution, Distribution::ParetoNormal);
    assert_eq!(config.forward.loss.r, Some(0.3));
    assert_eq!(config.forward.outages, vec![[10.0, 12.5]]);
    assert_eq!(config.backward.ordering, Ordering::Fifo);
    assert_eq!(config.backward.loss.model, LossModel::Bernoulli);
    assert_eq!(config.backward.loss.r, None);
    let written = toml::to_string(&config).unwrap();
    assert_eq!(NetsimConfig::from_toml_str(&written).unwrap(), config);
}

#[test]
fn negative_delay_is_refused_naming_the_field() {
    let mut config = NetsimConfig::default();
    config.backward.delay_s = -0.1;
    assert_eq!(invalid_message(&config), "backward.delay_s must be finite and >= 0, got -0.1");
    let err = DelayLine::<u8>::new(&config.backward, 0).unwrap_err();
    assert_eq!(
        err,
        ConfigError::Invalid { field: "delay_s".into(), message: "must be finite and >= 0, got -0.1".into() }
    );
}

#[test]
fn probabilities_outside_unit_interval_are_refused() {
    let mut config = NetsimConfig::default();
    config.forward.loss.p = 1.5;
    assert_eq!(invalid_message(&config), "forward.loss.p must be within [0, 1], got 1.5");
    let mut config = NetsimConfig::default();
    config.forward.duplicate = -0.01;
    assert_eq!(invalid_message(&config), "forward.duplicate must be within [0, 1], got -0.01");
    let mut config = NetsimConfig::default();
    config.backward.loss.one_minus_h = f64::NAN;
    assert!(invalid_message(&config).starts_with("backward.loss.one_minus_h must be within [0, 1]"));
    let mut config = NetsimConfig::default();
    config.forward.correlation = 1.0;
    assert_eq!(invalid_message(&config), "forward.correlation must be within [0, 1), got 1");
    assert_eq!(
        config.validate().unwrap_err().prefixed("netsim").to_string(),
        "netsim.forward.correlation must be within [0, 1), got 1"
    );
}

#[test]
fn unknown_names_in_toml_name_the_field() {
    let err = NetsimConfig::from_toml_str("[forward]\ndistribution = \"laplace\"\n").unwrap_err().to_string();
    assert!(err.contains("distribution"), "{err}");
    assert!(err.contains("laplace"), "{err}");
    let err = NetsimConfig::from_toml_str("[backward.loss]\nmodel = \"markov\"\n").unwrap_err().to_string();
    assert!(err.contains("loss.model must be one of"), "{err}");
    let err = NetsimConfig::from_toml_str("[forward]\nordering = \"lifo\"\n").unwrap_err().to_string();
    assert!(err.contains("ordering"), "{err}");
    let err = NetsimConfig::from_toml_str("[forward]\ndelay_ms = 100\n").unwrap_err().to_string();
    assert!(err.contains("delay_ms"), "{err}");
    // Validation runs after parsing.
    let err = NetsimConfig::from_toml_str("[forward]\ndelay_s = -1.0\n").unwrap_err().to_string();
    assert_eq!(err, "forward.delay_s must be finite and >= 0, got -1");
}

#[test]
fn empirical_table_must_exist_and_parse() {
    let mut config = NetsimConfig::default();
    config.forward.distribution = Distribution::Empirical;
    assert_eq!(invalid_message(&config), "forward.table_path is required with distribution = \"empirical\"");
    config.forward.table_path = Some("/nonexistent/teleop_delays.txt".into());
    let msg = invalid_message(&config);
    assert!(
        msg.starts_with(
            "forward.table_path could not be loaded: /nonexistent/teleop_delays.txt: cannot read"
        ),
        "{msg}"
    );
    assert!(DelayLine::<u8>::new(&config.forward, 0).is_err());

    let path = std::env::temp_dir().join(format!("teleop_netsim_bad_{}.txt", std::process::id()));
    std::fs::write(&path, "0.1\n0.2\nfast\n").unwrap();
    config.forward.table_path = Some(path.clone());
    let msg = invalid_message(&config);
    let err = DelayLine::<u8>::new(&config.forward, 0).unwrap_err().to_string();
    std::fs::remove_file(&path).ok();
    let expected = format!(
        "forward.table_path could not be loaded: {}:3: expected a delay in seconds, got \"fast\"",
        path.display()
    );
    assert_eq!(msg, expected);
    assert_eq!(format!("forward.{err}"), expected);

    config.forward.table_path = Some("t.txt".into());
    config.forward.jitter_s = 0.01;
    assert!(
        invalid_message(&config).starts_with("forward.jitter_s must be 0 with distribution = \"empirical\"")
    );
}

#[test]
fn inconsistent_options_are_refused() {
    let mut link = LinkConfig { reorder: 0.1, ordering: Ordering::Fifo, ..LinkConfig::default() };
    assert!(link
        .validate()
        .unwrap_err()
        .to_string()
        .starts_with("reorder must be 0 with ordering = \"fifo\""));
    link.ordering = Ordering::Overtake;
    link.reorder_gap = 0;
    assert_eq!(link.validate().unwrap_err().to_string(), "reorder_gap must be >= 1, got 0");
    link.reorder_gap = 1;
    link.outages = vec![[1.0, 2.0], [3.0, 3.0]];
    assert_eq!(
        link.validate().unwrap_err().to_string(),
        "outages[1] must be [start_s, end_s] with 0 <= start_s < end_s, got [3, 3]"
    );
    link.outages.clear();
    link.queue_limit_packets = 0;
    assert_eq!(link.validate().unwrap_err().to_string(), "queue_limit_packets must be >= 1, got 0");
    link.queue_limit_packets = 1;
    link.rate_bytes_per_s = f64::INFINITY;
    assert!(link.validate().unwrap_err().to_string().starts_with("rate_bytes_per_s must be finite"));
}

#[test]
fn relative_table_paths_resolve_against_the_file_directory() {
    let mut config = NetsimConfig::default();
    config.forward.table_path = Some("tables/wifi.txt".into());
    config.backward.table_path = Some("/abs/lte.txt".into());
    config.resolve_paths(std::path::Path::new("/scenarios"));
    assert_eq!(config.forward.table_path.unwrap(), std::path::PathBuf::from("/scenarios/tables/wifi.txt"));
    assert_eq!(config.backward.table_path.unwrap(), std::path::PathBuf::from("/abs/lte.txt"));
}
