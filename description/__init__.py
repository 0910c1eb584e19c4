"""The one system description shared by the plant and the controller: parameters, names, MJCF."""
