"""An MLServer runtime for a gazegate ONNX export (written by `gazegate export --mlserver`).

It runs the graph with ONNX Runtime on the CPU and answers the Open Inference Protocol with the
raw detection head, which `gazegate serve --detector oip://...` decodes itself. MLServer loads
it by the `implementation` of `model-settings.json` beside it.
"""

import os

import numpy as np
import onnxruntime as ort
from mlserver import MLModel
from mlserver.codecs import NumpyCodec
from mlserver.types import InferenceRequest, InferenceResponse


class GazegateOnnx(MLModel):
    async def load(self) -> bool:
        path = self.settings.parameters.uri
        if not os.path.isabs(path):
            path = os.path.join(os.path.dirname(self.settings._source), path)
        options = ort.SessionOptions()
        # One thread per call and no spinning: the service keeps several calls in flight.
        options.intra_op_num_threads = int(os.environ.get("GAZEGATE_ORT_THREADS", "1"))
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        self.output_name = self.session.get_outputs()[0].name
        return True

    async def predict(self, payload: InferenceRequest) -> InferenceResponse:
        images = NumpyCodec.decode_input(payload.inputs[0])
        (head,) = self.session.run([self.output_name], {self.input_name: images})
        return InferenceResponse(
            model_name=self.name,
            outputs=[NumpyCodec.encode_output(self.output_name, np.ascontiguousarray(head))],
        )
