# C++ messages and gRPC stubs generated from the .proto files into viper_proto.
set(VIPER_PROTOS env.proto captioner.proto learner.proto)
set(VIPER_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${VIPER_PROTO_OUT}/proto)

set(VIPER_PROTO_SRCS)
foreach(proto ${VIPER_PROTOS})
  get_filename_component(stem ${proto} NAME_WE)
  set(out_base ${VIPER_PROTO_OUT}/proto/${stem})
  set(outputs ${out_base}.pb.cc ${out_base}.pb.h ${out_base}.grpc.pb.cc ${out_base}.grpc.pb.h)
  # Run from the project root so generated includes read "proto/env.pb.h".
  add_custom_command(
    OUTPUT ${outputs}
    COMMAND ${Protobuf_PROTOC_EXECUTABLE}
      --proto_path=${PROJECT_SOURCE_DIR}
      --cpp_out=${VIPER_PROTO_OUT}
      --grpc_out=${VIPER_PROTO_OUT}
      --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>
      ${CMAKE_CURRENT_SOURCE_DIR}/${proto}
    DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${proto} gRPC::grpc_cpp_plugin
    COMMENT "Generating C++ and gRPC code from proto/${proto}"
    VERBATIM)
  list(APPEND VIPER_PROTO_SRCS ${out_base}.pb.cc ${out_base}.grpc.pb.cc)
endforeach()

add_library(viper_proto ${VIPER_PROTO_SRCS})
target_include_directories(viper_proto PUBLIC ${VIPER_PROTO_OUT})
target_link_libraries(viper_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
