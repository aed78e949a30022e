"""Everything that turns photos into a groom: capture input, orientation maps,
projection, fitting, rendering and metrics. Builds on :mod:`prior`; never
imported by it."""
