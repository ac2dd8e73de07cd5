"""ampc.control"""
