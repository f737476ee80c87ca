//! The actor-critic of spec emerald.md §7: the actor and critic networks with the slow
//! critic, imagination in the world model's latent space with per-start attention caches,
//! λ-returns with percentile normalisation, and the full agent training step.

pub mod actor_critic;
pub mod config;
pub mod imagination;
pub mod train;

pub use actor_critic::ActorCritic;
pub use config::AgentConfig;
pub use imagination::{
    Actions, ImaginedStep, Starts, Trajectory, imagine, imagine_actions, imagine_stream,
    imagine_with, start_chunks, starts, starts_from,
};
pub use train::{Agent, AgentReport, ImaginedLosses};
