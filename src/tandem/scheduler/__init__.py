"""The Transformer planner & scheduler: configuration, model, behaviour-cloning training, policy."""
