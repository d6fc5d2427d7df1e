"""The plant: vehicle data, kinematics, rigid-body and hydrodynamic dynamics, the thruster chain,
disturbance scenarios and the batched RK4 simulator (docs/vehicle_model.md).

Nothing here knows about controllers or learning. Submodules are imported on demand.
"""
