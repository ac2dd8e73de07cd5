"""ampc.experiments"""
