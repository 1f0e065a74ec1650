"""Audits of shipped artefacts: train / evaluation leakage (:mod:`kintsugi_sim.audit.leakage`)."""
