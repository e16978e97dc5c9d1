//! teleop-netsim
