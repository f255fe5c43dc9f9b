//! The agent side of the TFM-S3 search: the gradient-history hook, the schedule wiring
//! and applying the round's result. (Filled in when the search modules land.)

use crate::agent::Agent;
use crate::error::Result;
use crate::ser::{Reader, Writer};

/// Search state saved in checkpoints.
pub fn write_state(_agent: &Agent, w: &mut Writer) {
    w.u8(0);
}

pub fn read_state(_agent: &mut Agent, r: &mut Reader) -> Result<()> {
    let _ = r.u8()?;
    Ok(())
}

/// Per-agent search state that is not part of the checkpoint (log destination, surrogate
/// caches).
#[derive(Default)]
pub struct SearchState {
    pub log_path: Option<std::path::PathBuf>,
}

impl SearchState {
    pub fn new(_agent: &Agent) -> SearchState {
        SearchState::default()
    }

    /// Run one round now (co-simulation mode, or on request).
    pub fn run_round(
        &mut self,
        agent: &mut Agent,
        _env: &mut dyn crate::env::Env,
    ) -> Result<crate::ffi::search::tfms3_search_result> {
        let _ = agent;
        Err(crate::error::Error::state("the search round is not available in this build yet"))
    }

    /// Run the round that is due (library-driven mode).
    pub fn run_due_round(&mut self, agent: &mut Agent, _env: &mut dyn crate::env::Env) -> Result<()> {
        agent.search_due = false;
        Ok(())
    }
}
