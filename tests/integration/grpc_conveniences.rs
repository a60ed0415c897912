//! What users of gRPC services take for granted: compressed messages (gzip, zstd), the standard
//! health service and server reflection, the last two open without a key.

use stagger_proto::v1::annotation_client::AnnotationClient;
use tonic::codec::CompressionEncoding;
use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_reflection::pb::v1::ServerReflectionRequest;
use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;

use crate::harness::{Bearer, TestServer, annotate, cartpole_states, usage};

async fn channel(t: &TestServer) -> Channel {
    Channel::from_shared(t.server().grpc_url())
        .unwrap()
        .connect()
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn compressed_requests_and_responses_are_accepted_and_charged_alike() {
    let t = TestServer::start().await;
    let (_, key) = t.account("zip", 1_000).await;
    let bearer = Bearer::key(&key).expect("ascii key");
    let mut plain = t.client(Some(&key)).await;
    let run = plain
        .open_run(stagger_proto::v1::OpenRunRequest {
            expert: "cartpole".into(),
            environment: String::new(),
            budget_cap: None,
            label: "compressed".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .run_id;
    let states = cartpole_states(40, 2);
    let expected = annotate(&mut plain, &run, "plain", &states).await.unwrap();
    for (i, encoding) in [CompressionEncoding::Gzip, CompressionEncoding::Zstd]
        .into_iter()
        .enumerate()
    {
        let mut c = AnnotationClient::with_interceptor(channel(&t).await, bearer.clone())
            .send_compressed(encoding)
            .accept_compressed(encoding);
        let got = annotate(&mut c, &run, &format!("zip{i}"), &states)
            .await
            .unwrap_or_else(|e| panic!("{encoding:?}: {e:?}"));
        assert_eq!(got.actions, expected.actions, "{encoding:?}");
        assert_eq!((got.charged, got.replayed), (40, false));
        // A compressed retry replays.
        let again = annotate(&mut c, &run, &format!("zip{i}"), &states)
            .await
            .unwrap();
        assert!(again.replayed);
    }
    assert_eq!(usage(&mut plain, &run).await.spent, 120);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_health_service_answers_without_a_key_for_the_server_and_each_service() {
    let t = TestServer::start().await;
    let mut health = HealthClient::new(channel(&t).await);
    for service in ["", "annotation.v1.Annotation", "annotation.v1.Admin"] {
        let r = health
            .check(HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap_or_else(|e| panic!("{service:?}: {e:?}"))
            .into_inner();
        assert_eq!(r.status(), ServingStatus::Serving, "{service:?}");
    }
    let unknown = health
        .check(HealthCheckRequest {
            service: "no.such.Service".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(unknown.code(), tonic::Code::NotFound);
    // The API itself still wants a key.
    let mut anonymous = t.client(None).await;
    let e = anonymous
        .get_usage(stagger_proto::v1::GetUsageRequest::default())
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_and_describes_the_services_without_the_proto_file() {
    let t = TestServer::start().await;
    let mut reflection = ServerReflectionClient::new(channel(&t).await);
    let requests = [
        MessageRequest::ListServices(String::new()),
        MessageRequest::FileContainingSymbol("annotation.v1.Annotation".into()),
    ]
    .map(|m| ServerReflectionRequest {
        host: String::new(),
        message_request: Some(m),
    });
    let mut answers = reflection
        .server_reflection_info(tokio_stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let listed = match answers.message().await.unwrap().unwrap().message_response {
        Some(MessageResponse::ListServicesResponse(l)) => {
            l.service.into_iter().map(|s| s.name).collect::<Vec<_>>()
        }
        other => panic!("{other:?}"),
    };
    for name in [
        "annotation.v1.Annotation",
        "annotation.v1.Admin",
        "grpc.health.v1.Health",
    ] {
        assert!(listed.iter().any(|s| s == name), "{name} not in {listed:?}");
    }
    match answers.message().await.unwrap().unwrap().message_response {
        Some(MessageResponse::FileDescriptorResponse(f)) => {
            assert!(!f.file_descriptor_proto.is_empty());
            let text = String::from_utf8_lossy(&f.file_descriptor_proto[0]).into_owned();
            assert!(text.contains("AnnotateRequest"), "{text}");
        }
        other => panic!("{other:?}"),
    }
}
