"""ampc.sim"""
