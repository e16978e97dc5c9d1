//! teleop-scenarios
