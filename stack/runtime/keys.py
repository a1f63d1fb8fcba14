"""The reserved key chunks under bw/<robot>/: liveliness, lockstep, parameters, services."""

ALIVE = "@alive"  # bw/<robot>/@alive/<node>: a liveliness token while the node lives
LOCKSTEP = "@lockstep"  # bw/<robot>/@lockstep/<node>: a token while it takes part in lockstep
PARAM = "@param"  # bw/<robot>/<node>/@param?op=list|get: read parameters
PARAM_SET = "@param/set"  # bw/<robot>/<node>/@param/set?name=N: set one (a key of its own for access control)
SERVICE = "@srv"  # bw/<robot>/<node>/@srv/<name>: JSON request/reply services
