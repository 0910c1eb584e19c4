"""The one system description shared by the plant and the controller: parameters, names, MJCF,
and the state log format (`state_log`)."""
