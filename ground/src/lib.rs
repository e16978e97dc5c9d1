//! The ground side (SPEC sections 3, 5, 6): predictors, controllers,
//! references, certification and the station core (no I/O).

pub mod controllers;
