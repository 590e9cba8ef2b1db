"""Deployment: the tuned stack written as a numpy bundle for ``rrdeploy``, the car runtime
(:mod:`rrjax.deploy.bundle`: ``rrjax export``), and driving a bundle on the virtual car."""
