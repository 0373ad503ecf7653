//! A mechanical model coupled to the boards of a mock bus.
//!
//! The boards' built-in motors carry nothing. An outside model (a whole simulated arm, whose
//! joints load each other) takes over their encoders instead: the wire calls it whenever
//! virtual time is about to move on, so it integrates on exactly the duties the boards applied
//! until then and feeds their encoders before they next read them. That keeps the coupling in
//! virtual time whatever drives the bus (a paced port at wall-clock speed, the simulator, a
//! test), with no thread of its own.

/// A model the wire advances with its virtual time ([`super::MockBus::attach_plant`]).
pub trait CoupledPlant: Send {
    /// Integrates up to `t_ns` of virtual time: read the boards' duties and brake outputs
    /// through their [`super::JointHandle`]s and set their encoders
    /// ([`super::JointHandle::set_external_counts`]). Called with non-decreasing times.
    fn advance_to(&mut self, t_ns: u64);
}
