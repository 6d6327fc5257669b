"""Planning: references and Phi, lifting, progress, handoff transitions, consensus, limits, fallback."""
