//! Worlds that drive the robot's real decision core (crate `moderator`) in virtual time: the
//! harness that runs one decision cycle on a virtual clock with every message through the
//! real codec ([`harness`]), the one world model ([`world`]), the one simulated-pole CPM builder ([`pole`]), the seed paper's KPIs from a log ([`kpi`]), the seed paper's V2X
//! run ([`simulate`]) and the Monte-Carlo safety campaign ([`campaign`]), all drawing from one
//! seeded PRNG ([`rng`]) so that every scenario replays bit-identically from its seed. The
//! floor table is ARCHITECTURE.md's.

pub mod campaign;
pub mod harness;
pub mod kpi;
pub mod pole;
pub mod rng;
pub mod simulate;
pub mod sumo;
pub mod world;
