"""footfall.sim_backends"""
