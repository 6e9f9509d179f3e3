//! A participant of the gossip: what it publishes and what it does with its slots, and one
//! tick of it over any [`Transport`] at a time it is given.

use crate::{Node, Payload, Slots, Transport, Version, step_node};

/// A participant of a run: produces its own payload over time and uses its slots.
pub trait Agent {
    /// The payload it publishes.
    type Payload: Payload;
    /// Mission tick `t`: new measurements arrive; returns a new version of the own payload to
    /// publish, if any (versions must increase).
    fn step(&mut self, t: u64) -> Option<(Version, Self::Payload)>;
    /// The slots changed at tick `t` (the agent may recompute its global result, or defer).
    fn on_slots(&mut self, t: u64, slots: &Slots<Self::Payload>);
    /// The run ended: a last chance to compute from the final slots.
    fn finish(&mut self, slots: &Slots<Self::Payload>);
    /// A tick after the mission: the agent may still publish a new version (e.g. its own data
    /// refined with what it learnt from the others). Default: nothing.
    fn idle(&mut self, _t: u64, _slots: &Slots<Self::Payload>) -> Option<(Version, Self::Payload)> {
        None
    }
    /// Whether the agent has nothing more to publish unless its slots change. The run's settling
    /// phase ends only when the slots agree and every live agent is settled. Default: true.
    fn settled(&self) -> bool {
        true
    }
}

/// One tick of `agent` at time `now` (a tick count of the caller's clock: the simulator's, or a
/// robot process's own): during its `mission` the agent steps (new measurements arrive, it may
/// publish a new version), afterwards it idles (and may still publish); then `node` gossips over
/// `transport` ([`step_node`]), and if any slot changed the agent hears of it
/// ([`Agent::on_slots`]). Returns whether the slots changed.
pub fn drive<A: Agent, T: Transport>(
    agent: &mut A,
    node: &mut Node<A::Payload>,
    transport: &mut T,
    now: u64,
    mission: bool,
) -> bool {
    let mut changed = false;
    let own = if mission { agent.step(now) } else { agent.idle(now, node.slots()) };
    if let Some((v, p)) = own {
        changed |= node.publish(v, p);
    }
    changed |= step_node(node, transport, now);
    if changed {
        agent.on_slots(now, node.slots());
    }
    changed
}
