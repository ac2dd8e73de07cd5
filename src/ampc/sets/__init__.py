"""ampc.sets"""
