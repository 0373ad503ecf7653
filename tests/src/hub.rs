//! The multi-drop hub: what the host sends reaches every board; what boards send reaches the host.
