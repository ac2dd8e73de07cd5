"""ampc.estimation"""
