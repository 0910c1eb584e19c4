"""The CANopen CiA 402 drive profile: the object dictionary, the PDO layouts and the master.

`profile` holds what both sides share (object indices, the power state machine's words, the
EDS check and the SI factors, the PDO layouts); `master` is the daemon's side, built on the
``canopen`` package, with its drives' records in `drives` and their start-up by SDO in
`startup`. The emulated drives (the slaves) live with the plant
(`sim_bridge.cia402_nodes`).
"""
