"""ampc.models"""
