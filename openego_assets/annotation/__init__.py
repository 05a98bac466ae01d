"""Annotators: turn a clip (video frames, joints, existing labels) into primitives in our schema."""

from openego_assets.annotation.base import Annotator, AnnotatorError, ClipInput, ObjectTrack, VideoFrame

__all__ = ["Annotator", "AnnotatorError", "ClipInput", "ObjectTrack", "VideoFrame"]
