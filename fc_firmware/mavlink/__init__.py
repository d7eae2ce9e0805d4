"""The FC's MAVLink side on its ground links: the link (socket, peers, streams), the services
(dispatch, STATUSTEXT, pacing) and their protocol mixins (parameters, commands, setpoints,
telemetry)."""
