//! visync-agents: the distributed front end. Agent processes host bodies,
//! each on its own Zenoh peer session or, with `--shared-session`, all of a
//! process's bodies on one; a body's camera images travel only along the
//! visibility graph. Each body runs the core's pieces of step k (capture,
//! controller update, observer and plant advance: design.md §5) in the
//! simulator's order on the same bits, so a run is bit-identical to `visync
//! run` (design.md §9; the wire format is docs/protocol.md).

pub mod agent;
pub mod body;
pub mod group;
pub mod net;
pub mod protocol;
